"""Law "adaptive_super_twisting" (CONTRACT.md 5.7; Shtessel, Taleb, Plestan 2012), added as one module of
smcgen.laws and its registry line: the proof that a law is one room (issue 21).

Checked against the plain-NumPy implementation of tests/independent.py
(``simulate_adaptive_super_twisting``) on coupled4 (n = 4, m = 2, a non-identity B), in both engines
(bit for bit), with tanh, a per-input alpha0 and actuator limits with "freeze"; the exported C and a
small sweep give the simulation's numbers; the CLI runs it from a spec that has the table and refuses
bad values in the table (exit 2, naming the key).
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import needs_cc, shared_artifacts, smcgen_cli
from smcgen.apps.export import STRICT_FLAGS, SUPPRESSIONS, export_controller
from smcgen.apps.sweep import DEFAULT_METRICS, sweep
from smcgen.core.errors import SpecError
from smcgen.engines.simulator import simulate

sys.path.insert(0, str(Path(__file__).resolve().parent))
from independent import simulate_adaptive_super_twisting as independent
from plants import COUPLED4_PLANT

pytestmark = needs_cc

HERE = Path(__file__).resolve().parent
LAW = "adaptive_super_twisting"
TABLE = {"alpha0": 2.0, "omega1": 8.0, "gamma1": 2.0, "band": 0.02, "alpha_min": 0.05, "eta": 0.5, "beta_gain": 1.0}


def spec_text(**table: object) -> str:
    """coupled4_st.toml with law adaptive_super_twisting and its table (``table`` overriding TABLE)."""
    text = (HERE / "specs" / "coupled4_st.toml").read_text()
    text = text.replace('name = "coupled4_st"', 'name = "coupled4_ast"')
    text = text.replace('law = "super_twisting"', f'law = "{LAW}"')
    rows = "".join(f"{k} = {v!r}\n" for k, v in {**TABLE, **table}.items())
    return text.replace("[controller.super_twisting]\nk1 = 5\nk2 = 8\n", f"[controller.{LAW}]\n{rows}")


CTRL = {
    "F": [[2.0, 0.5], [-2.5, 1.5]],
    "Q": [[2.0, 0.5], [0.5, 1.0]],
    "gamma": [0.2, 0.1],
    "x1_ref": [0.5, -0.5],
    LAW: TABLE,
}
SCENARIOS = {
    "nominal": {
        "t_final": 3.0,
        "dt": 0.001,
        "x0": [0.5, -0.3, 0.2, 0.1],
        "disturbance": lambda t: np.array([0.2 * math.sin(2 * math.pi * t), 0.15 * math.cos(3 * t)]),
        "noise": None,
    },
    "tanh": {
        "t_final": 3.0,
        "dt": 0.001,
        "x0": [-0.4, 0.3, 0.0, 0.2],
        "disturbance": lambda t: np.array([0.2 * math.sin(2 * math.pi * t), 0.1]),
        "noise": None,
    },
}


@pytest.fixture(scope="module")
def art(tmp_path_factory):
    return shared_artifacts(tmp_path_factory, HERE / "specs" / "coupled4_ast.toml", spec_text())


def test_the_law_and_its_state(art) -> None:
    assert art.laws == [LAW]
    entry = art.law_entry(LAW)
    assert entry["controller_state"] == ["z1", "z2", "alpha1", "alpha2"] and entry["function"] == LAW
    assert entry["table"] == LAW
    assert entry["parameters"] == [f"{LAW}.{k}" for k in ("omega1", "gamma1", "band", "alpha_min", "eta", "beta_gain")]
    assert art.initial_controller_state(LAW).tolist() == [0.0, 0.0, 2.0, 2.0]
    assert art.resolve(overrides={f"{LAW}.alpha0": [1.0, 3.0]}).xc0.tolist() == [0.0, 0.0, 1.0, 3.0]
    names = art.parameter_names()
    assert f"{LAW}.eta" in names and "mu" not in names and "eta" not in names  # its own eta, namespaced


CASES = [
    ("nominal", {}, {}),
    ("tanh", {"switching": "tanh", "boundary_layer": 0.01}, {"switching": "tanh", "boundary_layer": 0.01}),
    ("nominal", {f"{LAW}.alpha0": [1.0, 3.0], f"{LAW}.beta_gain": 1.5}, {LAW: {**TABLE, "alpha0": [1.0, 3.0],
                                                                              "beta_gain": 1.5}}),
    ("nominal", {"scenario.u_max": [1.0, 0.6], "anti_windup": "freeze"}, {"anti_windup": "freeze"}),
]  # fmt: skip


@pytest.mark.parametrize(("scenario", "overrides", "ctrl"), CASES, ids=["sign", "tanh", "alpha0-beta", "freeze"])
def test_matches_the_independent_implementation(art, scenario, overrides, ctrl) -> None:
    scen = dict(SCENARIOS[scenario])
    if "scenario.u_max" in overrides:
        scen["u_max"] = overrides["scenario.u_max"]
    theirs = independent(COUPLED4_PLANT, {**CTRL, **ctrl}, scen)
    loop = simulate(art, scenario, overrides=overrides, engine="loop")
    fused = simulate(art, scenario, overrides=overrides, engine="fused")
    for name in ("x", "u", "s", "sigma", "vhat", "mode", "guard", "switched"):  # the engines agree bit for bit
        assert getattr(loop, name).tobytes() == getattr(fused, name).tobytes(), name
    assert theirs["status"] == "ok" and loop.summary()["status"] == "ok"
    # a discrete decision (sgn s, sgn(|s| - band), alpha > alpha_min) near a tie may go either way in
    # the last bit: compare tightly up to the first near-tie
    near = theirs["margin"] < 1e-9
    upto = int(np.argmax(near)) if np.any(near) else len(theirs["t"])
    assert upto > 300
    scale = 1 + np.abs(theirs["u"][:upto]).max()
    np.testing.assert_allclose(loop.x[:upto], theirs["x"][:upto], rtol=1e-9, atol=1e-10)
    # alpha sig(s)^(1/2) has slope alpha / (2 sqrt|s|): near s = 0 it magnifies rounding, hence the looser u
    np.testing.assert_allclose(loop.u[:upto], theirs["u"][:upto], rtol=1e-7, atol=1e-7 * scale)
    np.testing.assert_allclose(loop.s[:upto], theirs["s"][:upto], rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(loop.vhat[:upto], theirs["vhat"][:upto], rtol=1e-9, atol=1e-10)
    assert np.all(loop.mode == 0) and np.array_equal(loop.s, loop.sigma)
    if "anti_windup" in overrides:
        assert 0 < loop.summary()["saturated_fraction"] < 1  # the limits and freeze are exercised


def test_the_gains_adapt_and_s_reaches_the_band(art) -> None:
    """What 5.7 promises: alpha grows while |s| is outside the band, s is brought near it, alpha then shrinks."""
    res = simulate(art, "nominal")
    assert res.summary()["reach_time"] is not None
    k0, kpeak = 0, int(np.argmax(res.vhat))
    assert res.vhat[kpeak] > res.vhat[k0] * 1.5  # it grew from alpha0 while |s| > band
    late = res.t > 2.0
    assert np.abs(res.s[late]).max() < 0.1
    assert res.vhat[late].min() < res.vhat[kpeak]  # and shrank again inside the band


def test_a_small_sweep_is_its_simulations(art) -> None:
    runs = [{}, {"overrides": {f"{LAW}.omega1": 4.0}}, {"overrides": {f"{LAW}.band": 0.05}, "scenario": "tanh"}]
    got = sweep(art, runs, scenario="nominal", law=LAW, workers=1, progress=False)
    for run, row in zip(runs, got, strict=True):
        want = simulate(art, run.get("scenario", "nominal"), LAW, overrides=run.get("overrides")).summary()
        assert {k: row[k] for k in DEFAULT_METRICS} == {k: want.get(k) for k in DEFAULT_METRICS}
    assert got[1]["iae"] != got[0]["iae"]
    bad = sweep(art, [{"overrides": {f"{LAW}.band": 0}}], law=LAW, workers=1, progress=False)
    assert bad[0]["status"] == f"refused: controller.{LAW}.band: expected a positive number, found 0"


def test_export_matches_the_simulation(art, tmp_path) -> None:
    out = export_controller(art, tmp_path / "e", LAW)
    prefix = f"coupled4_ast_{LAW}"
    assert f"COUPLED4_AST_ADAPTIVE_SUPER_TWISTING_P_{LAW}_omega1" in (out / f"{prefix}.h").read_text()
    cc = shutil.which(os.environ.get("CC", "cc")) or "cc"
    build = subprocess.run(
        [cc, *STRICT_FLAGS, *SUPPRESSIONS, "-O2", f"{prefix}.c", f"{prefix}_casadi.c", "example_main.c", "-lm", "-o",
         "controller"], cwd=out, capture_output=True, text=True, check=False,
    )  # fmt: skip
    assert build.returncode == 0, build.stderr
    sim = simulate(art, "nominal", LAW)
    y = sim.x[:1500]
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in y) + "\n"
    run = subprocess.run([str(out / "controller")], input=text, capture_output=True, text=True, check=True)
    got = np.loadtxt(run.stdout.splitlines(), ndmin=2)
    want = np.column_stack([sim.u, sim.u, sim.s, sim.sigma, sim.vhat, sim.mode, sim.guard, sim.switched])[:1500]
    assert np.array_equal(got, want)  # the same generated arithmetic: the same bits


def _cli(args: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``smcgen ARGS`` in this process (the exit status, stdout and stderr a process would give)."""
    return smcgen_cli(*args, cwd=cwd)


def test_cli_simulate_with_the_law(art, tmp_path) -> None:
    spec = tmp_path / "coupled4_ast.toml"
    spec.write_text(spec_text())
    res = _cli(["simulate", str(spec), "--law", LAW, "--artifacts", str(art.folder), "-o", "out"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert f"law {LAW}" in res.stdout
    header = (tmp_path / "out" / "trajectory.csv").read_text().splitlines()[0]
    assert header.endswith("s1,s2,sigma1,sigma2,vhat,mode")


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"band": 0}, f"controller.{LAW}.band: expected a positive number, found 0"),
        ({"alpha0": [1.0]}, f"controller.{LAW}.alpha0: expected 2 numbers, found 1"),
        ({"alpha0": [1.0, -1.0]}, f"controller.{LAW}.alpha0[1]: expected a positive number, found -1.0"),
        ({"eta": "fast"}, f"controller.{LAW}.eta: expected a number, found string 'fast'"),
        ({"kappa": 1}, f"controller.{LAW}: unknown key 'kappa'"),
    ],
    ids=["band-zero", "alpha0-length", "alpha0-negative", "eta-string", "unknown-key"],
)
def test_bad_values_in_the_table_are_refused(tmp_path, table, message) -> None:
    from smcgen.model.spec import parse_spec

    text = spec_text(**table)
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    import tomllib

    with pytest.raises(SpecError) as exc:
        parse_spec(tomllib.loads(text))
    assert str(exc.value).startswith(message)
    if table == {"band": 0}:  # the command line: exit 2, one line naming the key, nothing written
        res = _cli(["simulate", str(spec), "-o", "out"], tmp_path)
        assert res.returncode == 2 and message in res.stderr and "Traceback" not in res.stderr
        assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_a_spec_without_the_table_is_refused(tmp_path) -> None:
    import tomllib

    from smcgen.model.spec import parse_spec

    text = (
        spec_text().split(f"[controller.{LAW}]")[0] + "[scenario.nominal]" + spec_text().split("[scenario.nominal]")[1]
    )
    with pytest.raises(SpecError, match=rf"controller.{LAW}: missing required table \(law '{LAW}' needs alpha0"):
        parse_spec(tomllib.loads(text))
    with pytest.raises(SpecError, match=rf"controller.{LAW}: expected a table \{{alpha0, omega1"):
        parse_spec(tomllib.loads(text.replace("[controller]\n", f"[controller]\n{LAW} = 1\n")))
