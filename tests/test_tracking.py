"""Reference tracking (CONTRACT.md 5.2): the laws on e = y - x_r with f~ = f(y) + A21 x1r + A22 x2r - d/dt x2r.

A reference of zeros is the regulation run bit for bit; the loop and fused engines agree bit for
bit (with limits and sub-steps too); the runs match the independent implementation on the paper
plant and on coupled4 (n = 4, m = 2, x1_ref defaulted to the x1 part of x0 - x_r(0)); columns and
metrics; the consistency check (symbolic, numeric, and re-checked at run time); export; sweeps;
every bad reference gets one message with exit 2.
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from conftest import PAPER_SPEC, ROOT, needs_cc, shared_artifacts, smcgen_run
from feature_helpers import compare, independent, same_bits
from plants import COUPLED4, PAPER, SPECS
from smcgen.core.errors import SpecError
from smcgen.engines.simulator import simulate, write_results

pytestmark = needs_cc

C4_SPEC = SPECS / "coupled4_track.toml"
PAPER_TRACK = """
[scenario.track]
t_final = 2.0
dt = 0.001
x0 = [0.4, 0.2, 0.2]
disturbance = ["0.2*sin(1.5*pi*t)"]
reference = ["0.2*sin(t)", "0.2*cos(t)", "-0.2*sin(t)"]

[scenario.zero]
t_final = 2.0
dt = 0.001
x0 = [0.4, 0.2, 0.2]
disturbance = ["0.2*sin(1.5*pi*t)"]
reference = ["0", "0", "0"]
"""


def paper_ref(t):
    """x_r = 0.2 [sin t, cos t, -sin t] and its derivative, by hand."""
    s, c = math.sin(t), math.cos(t)
    return np.array([0.2 * s, 0.2 * c, -0.2 * s]), np.array([0.2 * c, -0.2 * s, -0.2 * c])


def c4_ref(t):
    """tests/specs/coupled4_track.toml, scenario track, and its derivative, by hand."""
    s, c, s2, c2 = math.sin(t), math.cos(t), math.sin(2 * t), math.cos(2 * t)
    r = [0.3 * s, 0.2 * c2, 0.3 * c - 0.06 * s - 0.1 * c2, -0.4 * s2 + 0.21 * s - 0.3 * c + 0.1 * c2]
    d = [0.3 * c, -0.4 * s2, -0.3 * s - 0.06 * c + 0.2 * s2, -0.8 * c2 + 0.21 * c + 0.3 * s - 0.2 * s2]
    return np.array(r), np.array(d)


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    text = PAPER_SPEC.read_text().replace("t_final = 20.0", "t_final = 2.0") + PAPER_TRACK
    return shared_artifacts(tmp_path_factory, PAPER_SPEC, text)  # once per session (conftest)


@pytest.fixture(scope="module")
def c4(tmp_path_factory):
    return shared_artifacts(tmp_path_factory, C4_SPEC)


def test_a_zero_reference_is_the_regulation_run_bit_for_bit(paper, c4):
    for art, laws in ((paper, ("adaptive", "reference", "super_twisting")), (c4, ("adaptive", "super_twisting"))):
        for law in laws:
            for engine in ("loop", "fused"):
                reg = simulate(art, "nominal", law, engine=engine)
                zero = simulate(art, "zero", law, engine=engine)
                for f in ("x", "x_final", "u", "s", "sigma", "vhat", "mode", "guard", "switched"):
                    assert np.array_equal(getattr(reg, f), getattr(zero, f)), (law, f)
                sr, sz = reg.summary(), zero.summary()
                for k in ("iae", "ise", "control_energy", "control_total_variation", "reach_time", "final_state"):
                    assert sr[k] == sz[k], k
                assert sz["final_error"] == sz["final_state"] and np.array_equal(zero.x_ref, np.zeros_like(zero.x))


@pytest.mark.parametrize("K", [1, 2])
def test_loop_and_fused_agree_bit_for_bit(paper, c4, K):
    cases = [
        (paper, "adaptive", {}),
        (paper, "reference", {"scenario.u_max": [60.0], "anti_windup": "freeze"}),
        (c4, "super_twisting", {"scenario.u_max": [3.0, 2.0], "scenario.du_max": [0.5, 0.5]}),
        (c4, "adaptive", {}),
    ]
    for art, law, ov in cases:
        ov = {"scenario.t_final": 0.8, "scenario.plant_substeps": K, **ov}
        loop = simulate(art, "track", law, overrides=ov)
        fused = simulate(art, "track", law, overrides=ov, engine="fused")
        assert loop.ok and loop.x_ref is not None
        same_bits(loop, fused, ("t", "x", "x_final", "u", "s", "sigma", "vhat", "mode", "x_ref", "x_ref_final"))


CASES = [
    ("paper", "adaptive", {}),
    ("paper", "fixed", {}),
    ("paper", "barrier", {}),
    ("paper", "reference", {}),
    ("paper", "super_twisting", {}),
    ("coupled4", "adaptive", {}),
    ("coupled4", "reference", {}),
    ("coupled4", "super_twisting", {}),
    ("coupled4", "adaptive", {"u_max": [20.0, 15.0], "plant_substeps": 3}),
]


@pytest.mark.parametrize(("case", "law", "extra"), CASES)
def test_matches_the_independent_implementation(paper, c4, case, law, extra):
    if case == "paper":
        art, c, ref, scen = paper, PAPER, paper_ref, dict(PAPER.scenarios["nominal"], t_final=2.0)
    else:
        ctrl = {k: v for k, v in COUPLED4.ctrl.items() if k != "x1_ref"}  # defaulted: x1 of x0 - x_r(0)
        art, c, ref = c4, COUPLED4, c4_ref
        c = type(c)(c.plant, ctrl, c.scenarios, c.spec, c.laws)
        scen = dict(COUPLED4.scenarios["nominal"], t_final=2.0)
    ov = {f"scenario.{k}": v for k, v in extra.items()}
    res = simulate(art, "track", law, overrides=ov)
    mine = independent(c.plant, c.ctrl, dict(scen, reference=ref, **extra), law)
    compare(res, mine, {"x_ref": (res.x_ref, mine["x_ref"])})
    np.testing.assert_allclose(res.x_ref_final, mine["x_ref_final"], rtol=1e-14, atol=1e-15)
    if case == "coupled4":
        assert art.resolve(law, "track").values["x1_ref"] == pytest.approx([0.5, -0.5], abs=1e-15)


def test_columns_and_metrics(paper, tmp_path):
    res = simulate(paper, "track", "adaptive")
    write_results(res, tmp_path)
    with open(tmp_path / "trajectory.csv") as fh:
        header = next(csv.reader(fh))
    assert header == ["t", "x", "y", "z", "ref_x", "ref_y", "ref_z", "u1", "s1", "sigma1", "vhat", "mode"]
    data = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    want = np.array([paper_ref(k * 1e-3)[0] for k in range(len(res.t))])
    np.testing.assert_allclose(data[:, 4:7], want, rtol=1e-15, atol=1e-17)
    s = json.loads((tmp_path / "summary.json").read_text())
    e = res.x - res.x_ref
    assert s["iae"] == float(1e-3 * np.abs(e).sum()) and s["ise"] == float(1e-3 * (e**2).sum())
    assert s["final_error"] == (res.x_final - paper_ref(2.0)[0]).tolist()
    assert s["final_state"] == res.x_final.tolist()
    # it tracks: the x1 error decays along the surface (x2 chatters, as in regulation)
    e1 = np.linalg.norm(e[:, :2], axis=1)
    assert e1[-200:].max() < 0.25 * e1[0]


def test_consistency_is_checked_at_every_sample_and_again_at_run_time(c4, tmp_path):
    entry = c4.manifest["scenarios"]["param"]["reference"]
    assert entry["check"] == "numeric" and c4.manifest["scenarios"]["track"]["reference"]["check"] == "symbolic"
    assert simulate(c4, "param", "adaptive").ok  # k2 = 0.5: consistent
    with pytest.raises(SpecError) as gate_err:
        c4.resolve("adaptive", "param", {"plant.k2": 0.6})
    # the same message on the spec path (a spec written with k2 = 0.6)
    from smcgen.core._toml import read_toml
    from smcgen.model.spec import parse_spec

    raw = read_toml(C4_SPEC)
    raw["plant"]["parameters"]["k2"] = 0.6
    with pytest.raises(SpecError) as spec_err:
        parse_spec(raw)
    assert str(gate_err.value) == str(spec_err.value)
    assert str(spec_err.value).startswith(
        "scenario.param.reference: the x1 equations are not satisfied: d/dt q1_r - (p1_r + q1_r/5 + q2_r/2) = "
        "-k2*sin(t)/5 + k2*cos(t) + sin(t)/10 - cos(t)/2 (|residual| = 0.1"
    )
    # a symbolic proof holds for every parameter value: no check at run time
    assert c4.resolve("adaptive", "track", {"plant.k2": 0.6}).tracks


def test_export_matches_the_simulation(paper, c4, tmp_path):
    from smcgen.apps.export import export_controller
    from test_export import _build

    for art, law, ov, P in (
        (paper, "adaptive", {}, "plasma_torch_adaptive"),
        (
            c4,
            "super_twisting",
            {"scenario.u_max": [3.0, 2.0], "anti_windup": "freeze"},
            "coupled4_track_super_twisting",
        ),
    ):
        ov = {"scenario.t_final": 1.0, **ov}
        sim = simulate(art, "track", law, overrides=ov)
        out = export_controller(art, tmp_path / P, law, "track", ov)
        built = _build(out, P)
        assert built.returncode == 0 and built.stderr == "", built.stderr
        assert json.loads((out / "export.json").read_text())["reference"]["tracked"] is True
        rows = np.column_stack([sim.t, sim.x])
        text = "\n".join(" ".join(repr(float(v)) for v in row) for row in rows) + "\n"
        run = subprocess.run([str(out / "controller")], input=text, capture_output=True, text=True, check=True)
        got = np.loadtxt(run.stdout.splitlines(), ndmin=2)
        cols = [sim.u, sim.u, sim.s, sim.sigma, sim.vhat, sim.mode, sim.guard, sim.switched]
        want = np.column_stack(cols + ([sim.u_cmd] if sim.u_cmd is not None else []))
        assert np.array_equal(got, want)


def test_sweep_of_a_tracking_scenario(c4):
    from smcgen.apps.sweep import sweep

    runs = [{"x0": [0.4, -0.2, 0.1, 0.0]}, {"overrides": {"mu": 40.0}}, {"law": "super_twisting"}]
    got = sweep(c4, runs, scenario="track", law="adaptive", workers=1, progress=False)
    for run, row in zip(runs, got, strict=True):
        s = simulate(c4, "track", run.get("law", "adaptive"), overrides=run.get("overrides"), x0=run.get("x0"))
        assert row["status"] == "ok" and row["iae"] == s.summary()["iae"]


BAD = [
    (["sin(t)", "1", "0"], "scenario.track.reference: the x1 equations are not satisfied: d/dt x_r - y_r = cos(t) - 1"),
    (["0.2*sin(t)", "0.2*cos(t)"], "scenario.track.reference: expected 3 expressions (one per state), found 2"),
    ("0", "scenario.track.reference: expected a list of 3 expression strings (x_r(t), one per state), found '0'"),
    (["x", "0", "0"], "scenario.track.reference[0]: expected an expression in t and the plant parameters only"),
    (["sign(t)", "0", "0"], "scenario.track.reference[0]: expected a reference whose derivative has no DiracDelta"),
    (["max(t, 0)", "0", "0"], "scenario.track.reference[0]: expected a reference whose derivative has no Heaviside"),
    (["0", "0", "ifelse(t > 1, 1, 0)"], "scenario.track.reference[2]: expected a continuous reference"),
    (["0", "0", "ifelse(sin(t) > 0, t, 0)"], "scenario.track.reference[2]: expected ifelse conditions that compare t"),
    (["0.4", "0.2", "0"], "scenario.track.x0: expected x0 - x_r(0) with a non-zero x1 part"),
    (["log(t - 1)", "0", "0"], "scenario.track.reference[0]: expected a real, finite value at t = 0"),
]


@pytest.mark.parametrize(("ref", "message"), BAD, ids=[str(b[0]) for b in BAD])
def test_bad_references(ref, message, tmp_path):
    from smcgen.core._toml import read_toml
    from smcgen.model.spec import parse_spec

    raw = read_toml(PAPER_SPEC)
    raw["controller"].pop("x1_ref")
    raw["scenario"]["track"] = dict(raw["scenario"]["nominal"], reference=ref, x0=[0.4, 0.2, 0.2])
    with pytest.raises(SpecError) as err:
        parse_spec(raw)
    assert str(err.value).startswith(message), str(err.value)


def test_bad_reference_on_the_command_line(tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text(PAPER_SPEC.read_text() + PAPER_TRACK.replace('"0.2*cos(t)", "-0.2*sin(t)"', '"1", "0"'))
    r = smcgen_run(
        [sys.executable, "-m", "smcgen", "simulate", str(spec), "--scenario", "track", "-o", str(tmp_path / "o"),
         "--artifacts", str(tmp_path / "a")],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )  # fmt: skip
    assert r.returncode == 2
    assert r.stderr.startswith(
        "smcgen: error: scenario.track.reference: the x1 equations are not satisfied: d/dt x_r - y_r = cos(t)/5 - 1"
    )
    assert not (tmp_path / "a").exists() and not (tmp_path / "o").exists()
    # a reference is an expression: compiled, not an override
    with pytest.raises(SpecError, match=r"scenario\.reference: not a scenario key that can be set"):
        from smcgen.runtime.gate import apply_overrides

        apply_overrides({"controller": {}, "plant": {}, "scenario": {"s": {}}}, {"scenario.reference": ["0"]}, "s")


@pytest.mark.parametrize("state", ["ref_x", "ucmd1"])
def test_state_names_that_would_clash_with_the_new_columns(state):
    from smcgen.core._toml import read_toml
    from smcgen.model.spec import parse_spec

    raw = read_toml(PAPER_SPEC)
    raw["plant"]["states"] = ["x", "y", state]
    raw["plant"]["dynamics"] = ["y", state, f"a*x - b*y - {state} - c*x*y - x**3 + u + w"]
    with pytest.raises(SpecError) as err:
        parse_spec(raw)
    assert str(err.value) == (
        "plant.states: expected state names that differ from the columns of trajectory.csv with actuator limits "
        f"and a reference (ucmd1..ucmd1, ref_<state>), found {state!r}"
    )


def test_verify_defaults_x1_ref_as_the_runtime_does(c4):
    """Without x1_ref, (6)'s scale is the x1 part of x0 - x_r(0) in verify as in the gate (the same doubles)."""
    from smcgen.derivation.design import derive
    from smcgen.model.spec import load_spec
    from smcgen.verify.base import numeric_values

    d = derive(load_spec(C4_SPEC))
    x0 = np.array([0.5, -0.3])
    expected = {"track": (x0 - c4_ref(0.0)[0][:2]).tolist(), "nominal": x0.tolist()}  # by hand
    for scen, want in expected.items():
        ran = [float(v) for v in np.ravel(c4.resolve(scenario=scen, law="adaptive").values["x1_ref"])]
        checked = [float(numeric_values(d, scen, exact=True)[s]) for s in d.sym["x1_ref"][: d.n - d.m]]
        assert ran == want and checked == want, (scen, ran, checked)
