"""Actuator limits (CONTRACT.md 5.3): u_max, du_max per scenario, anti_windup "none" | "freeze".

Without the keys nothing changes (bit for bit); the loop and fused engines agree bit for bit; the
runs match the independent implementation on the paper plant and on coupled4 (n = 4, m = 2);
columns, metrics, a non-finite commanded input, export, sweeps and every bad value.
"""

from __future__ import annotations

import csv
import json
import sys

import numpy as np
import pytest

from conftest import PAPER_SPEC, ROOT, needs_cc, shared_artifacts, smcgen_run
from feature_helpers import compare, independent, same_bits
from plants import COUPLED4, PAPER
from smcgen.core.errors import SpecError
from smcgen.engines.simulator import simulate, write_results

pytestmark = needs_cc


@pytest.fixture(scope="module")
def coupled4(tmp_path_factory):

    return shared_artifacts(tmp_path_factory, COUPLED4.spec)  # once per session (conftest)


def _lim(u_max=None, du_max=None, freeze=False):
    ov = {}
    if u_max is not None:
        ov["scenario.u_max"] = u_max
    if du_max is not None:
        ov["scenario.du_max"] = du_max
    if freeze:
        ov["anti_windup"] = "freeze"
    return ov


def test_without_limits_nothing_changes(paper_artifacts):
    ov = {"scenario.t_final": 1.0}
    base = simulate(paper_artifacts, "noise_abrupt", "adaptive", overrides=ov)
    assert base.u_cmd is None and base.summary()["saturated_fraction"] == 0.0 and base.summary()["limits"] is None
    # anti_windup alone is no limit: the artifacts' step runs
    same_bits(base, simulate(paper_artifacts, "noise_abrupt", "adaptive", overrides={**ov, "anti_windup": "freeze"}))
    # limits that never bind give the same trajectory bit for bit (the clip is exact)
    wide = simulate(paper_artifacts, "noise_abrupt", "adaptive", overrides={**ov, **_lim([1e9], [1e9], True)})
    for f in ("x", "x_final", "u", "s", "sigma", "vhat", "mode"):
        assert np.array_equal(getattr(base, f), getattr(wide, f)), f
    assert np.array_equal(wide.u_cmd, wide.u) and wide.saturated_fraction == 0.0


@pytest.mark.parametrize("K", [1, 3])
def test_loop_and_fused_agree_bit_for_bit(paper_artifacts, coupled4, K):
    cases = [
        (paper_artifacts, "noise_abrupt", "adaptive", _lim([60.0], [25.0], True)),
        (paper_artifacts, "nominal", "reference", _lim(du_max=[10.0])),
        (coupled4, "nominal", "super_twisting", _lim([3.0, 2.0], freeze=True)),
        (coupled4, "nominal", "adaptive", _lim([20.0, 20.0], [2.0, 1.5])),
    ]
    for art, sc, law, lim in cases:
        ov = {"scenario.t_final": 0.6, "scenario.plant_substeps": K, **lim}
        loop = simulate(art, sc, law, overrides=ov)
        fused = simulate(art, sc, law, overrides=ov, engine="fused")
        assert loop.ok and loop.u_cmd is not None and loop.saturated_fraction > 0
        same_bits(loop, fused, ("t", "x", "x_final", "u", "u_cmd", "s", "sigma", "vhat", "mode", "guard"))


CASES = [
    ("paper", "nominal", "adaptive", {"u_max": [50.0]}, False),
    ("paper", "nominal", "adaptive", {"u_max": [50.0]}, True),
    ("paper", "abrupt", "adaptive", {"u_max": [80.0], "du_max": [30.0]}, True),
    ("paper", "noise", "fixed", {"du_max": [40.0]}, False),
    ("coupled4", "nominal", "adaptive", {"u_max": [20.0, 15.0], "du_max": [3.0, 2.0]}, True),
    ("coupled4", "nominal", "super_twisting", {"u_max": [2.0, 1.5]}, True),
    ("coupled4", "nominal", "super_twisting", {"u_max": [2.0, 1.5]}, False),
    ("coupled4", "nominal", "reference", {"u_max": [10.0, 10.0]}, True),
]


@pytest.mark.parametrize(("case", "scenario", "law", "lim", "freeze"), CASES)
def test_matches_the_independent_implementation(paper_artifacts, coupled4, case, scenario, law, lim, freeze):
    art, c = (paper_artifacts, PAPER) if case == "paper" else (coupled4, COUPLED4)
    t_final = 6.0 if scenario == "abrupt" else 1.5
    ov = {"scenario.t_final": t_final, **{f"scenario.{k}": v for k, v in lim.items()}}
    if freeze:
        ov["anti_windup"] = "freeze"
    res = simulate(art, scenario, law, overrides=ov)
    ctrl = dict(c.ctrl, anti_windup="freeze" if freeze else "none")
    mine = independent(c.plant, ctrl, dict(c.scenarios[scenario], t_final=t_final, **lim), law)
    compare(res, mine, {"u_cmd": (res.u_cmd, mine["u_cmd"])})
    assert res.saturated_fraction == pytest.approx(float(np.mean(np.any(mine["u"] != mine["u_cmd"], axis=1))), abs=2e-3)
    assert res.saturated_fraction > 0  # the limits bind in every case
    # the applied input respects the limits
    if "u_max" in lim:
        assert np.all(np.abs(res.u) <= np.array(lim["u_max"]))
    if "du_max" in lim:
        du = np.abs(np.diff(np.vstack([np.zeros(c.plant.m), res.u]), axis=0))
        assert np.all(du <= np.array(lim["du_max"]) * (1 + 1e-15))


def test_columns_and_metrics(paper_artifacts, tmp_path):
    ov = {"scenario.t_final": 0.5, **_lim([40.0], [20.0])}
    res = simulate(paper_artifacts, "nominal", "adaptive", overrides=ov)
    write_results(res, tmp_path)
    with open(tmp_path / "trajectory.csv") as fh:
        header = next(csv.reader(fh))
    assert header == ["t", "x", "y", "z", "u1", "ucmd1", "s1", "sigma1", "vhat", "mode"]
    data = np.loadtxt(tmp_path / "trajectory.csv", delimiter=",", skiprows=1)
    assert np.array_equal(data[:, 4], res.u[:, 0]) and np.array_equal(data[:, 5], res.u_cmd[:, 0])
    s = json.loads((tmp_path / "summary.json").read_text())
    u = res.u
    assert s["saturated_fraction"] == float(np.mean(u[:, 0] != res.u_cmd[:, 0]))
    assert s["control_energy"] == float(res.dt * (u**2).sum())  # on the applied input
    assert s["control_total_variation"] == float(np.abs(np.diff(u, axis=0)).sum())
    assert s["peak_abs_u"] == 40.0 < float(np.abs(res.u_cmd).max())
    assert s["limits"] == {"u_max": [40.0], "du_max": [20.0], "anti_windup": "none"}


def test_freeze_holds_the_integral_and_only_it(paper_artifacts):
    ov = {"scenario.t_final": 0.5, "switching": "tanh", "boundary_layer": 0.5, **_lim([25.0], freeze=True)}
    res = simulate(paper_artifacts, "nominal", "adaptive", overrides=ov, x0=[2.0, 0.0, 0.0])
    I = (res.sigma[:, 0] - res.s[:, 0]) / 0.1  # sigma = s + omega I (12)
    sat = res.saturated
    assert 0 < sat.sum() < len(sat)
    held = np.flatnonzero(sat[:-1])
    np.testing.assert_allclose(I[held + 1], I[held], rtol=1e-9, atol=1e-12)
    moved = np.flatnonzero(~sat[:-1])
    assert np.any(np.abs(I[moved + 1] - I[moved]) > 0)
    assert np.all(np.diff(res.vhat[: int(np.flatnonzero(res.mode > 0.5)[0])]) >= 0)  # v_a still adapts


def test_windup_numbers_in_docs(paper_artifacts):
    """docs/features.md: x0 = [2, 0, 0], tanh with delta = 0.5, u_max = 25, 10 s."""
    from smcgen.core.metrics import settling_time

    rows = {}
    for aw in ("none", "freeze"):
        ov = {"scenario.t_final": 10.0, "switching": "tanh", "boundary_layer": 0.5, "anti_windup": aw}
        res = simulate(paper_artifacts, "nominal", "adaptive", overrides={**ov, "scenario.u_max": [25.0]},
                       x0=[2.0, 0.0, 0.0])  # fmt: skip
        x1 = np.linalg.norm(res.x[:, :2], axis=1)
        I = (res.sigma[:, 0] - res.s[:, 0]) / 0.1
        rows[aw] = (res.summary()["iae"], float(np.abs(I).max()), float(res.x[:, 0].min()),
                    settling_time(res.t, x1, 0.02 * x1[0]), float(res.x_final[0]))  # fmt: skip
    assert rows["none"][0] == pytest.approx(7.915, abs=1e-3) and rows["freeze"][0] == pytest.approx(7.321, abs=1e-3)
    assert rows["none"][1] == pytest.approx(5.78, abs=0.01) and rows["freeze"][1] < 1e-3
    assert rows["none"][2] == pytest.approx(-0.0868, abs=1e-4) and rows["freeze"][2] > -1e-4
    assert rows["none"][3] is None and rows["freeze"][3] == pytest.approx(3.732, abs=1e-3)


def test_non_finite_command_fails_the_run_at_that_sample(paper_artifacts, tmp_path):
    ov = {"scenario.t_final": 0.1, "scenario.noise.power": 1e300, **_lim([50.0])}
    res = simulate(paper_artifacts, "noise", "adaptive", overrides=ov)
    assert res.failed_at == 0 and not res.ok
    assert res.status.startswith("failed: ucmd1 (the commanded input, before the actuator limits) is ")
    assert not np.isfinite(res.u[0, 0])  # a non-finite command is not clipped into a finite one
    r = smcgen_run(
        [sys.executable, "-m", "smcgen", "simulate", str(PAPER_SPEC), "--scenario", "noise", "--set",
         "scenario.noise.power=1e300", "--set", "scenario.u_max=[50.0]", "--set", "scenario.t_final=0.1",
         "--artifacts", str(paper_artifacts.folder), "-o", str(tmp_path / "o")],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )  # fmt: skip
    assert r.returncode == 3, r.stderr
    assert "ucmd1 (the commanded input, before the actuator limits)" in r.stderr
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["failed_at"] == 0


@pytest.mark.parametrize("freeze", [False, True])
def test_export_matches_the_simulation(paper_artifacts, coupled4, tmp_path, freeze):
    from smcgen.apps.export import export_controller
    from smcgen.engines.simulator import band_limited_noise
    from test_export import _build, _run

    ov = {"scenario.t_final": 0.8, **_lim([60.0], [25.0], freeze)}
    sim = simulate(paper_artifacts, "noise", "adaptive", overrides=ov)
    out = export_controller(paper_artifacts, tmp_path / "e", "adaptive", "noise", ov)
    res = _build(out, "plasma_torch_adaptive")
    assert res.returncode == 0 and res.stderr == "", res.stderr
    record = json.loads((out / "export.json").read_text())
    assert record["limits"]["anti_windup"] == ("freeze" if freeze else "none")
    assert record["controller_state"][-1] == "ubar_prev1" and record["log_fields"][-1] == "ucmd1"
    y = sim.x + band_limited_noise(800, 3, 1e-3, 1e-4, 0.01, seed=1)
    got = _run(out, y)
    want = np.column_stack([sim.u, sim.u, sim.s, sim.sigma, sim.vhat, sim.mode, sim.guard, sim.switched, sim.u_cmd])
    assert np.array_equal(got, want)
    # n = 4, m = 2, u_max only (du_max INFINITY in the struct)
    ov4 = {"scenario.t_final": 0.5, **_lim([3.0, 2.0], freeze=freeze)}
    sim4 = simulate(coupled4, "nominal", "super_twisting", overrides=ov4)
    out4 = export_controller(coupled4, tmp_path / "e4", "super_twisting", "nominal", ov4)
    assert _build(out4, "coupled4_super_twisting").returncode == 0
    assert "INFINITY" in (out4 / "coupled4_super_twisting.c").read_text()
    got4 = _run(out4, sim4.x)
    want4 = np.column_stack([sim4.u, sim4.u, sim4.s, sim4.sigma, sim4.vhat, sim4.mode, sim4.guard, sim4.switched,
                             sim4.u_cmd])  # fmt: skip
    assert np.array_equal(got4, want4)


def test_sweep_varies_the_limits(paper_artifacts):
    from smcgen.apps.sweep import sweep

    runs = [{"overrides": {"scenario.t_final": 0.5, "scenario.u_max": [u], "anti_windup": aw}}
            for u in (30.0, 90.0) for aw in ("none", "freeze")]  # fmt: skip
    runs.append({"overrides": {"scenario.u_max": [0.0]}})
    got = sweep(paper_artifacts, runs, workers=1, progress=False, engine="fused")
    for run, row in zip(runs[:4], got[:4], strict=True):
        s = simulate(paper_artifacts, "nominal", "adaptive", overrides=run["overrides"]).summary()
        assert row["status"] == "ok" and row["iae"] == s["iae"] and row["peak_abs_u"] == s["peak_abs_u"]
    assert got[4]["status"] == "refused: scenario.nominal.u_max[0]: expected a positive number, found 0.0"


BAD = [
    ("u_max", [0.0], "scenario.nominal.u_max[0]: expected a positive number, found 0.0"),
    ("u_max", [-5], "scenario.nominal.u_max[0]: expected a positive number, found -5"),
    ("u_max", [1.0, 2.0], "scenario.nominal.u_max: expected 1 number, found 2"),
    ("u_max", 50.0, "scenario.nominal.u_max: expected a list of 1 numbers, found float 50.0"),
    ("u_max", ["a"], "scenario.nominal.u_max[0]: expected a number, found string 'a'"),
    ("u_max", [float("inf")], "scenario.nominal.u_max[0]: expected a finite number, found inf"),
    ("du_max", [0], "scenario.nominal.du_max[0]: expected a positive number, found 0"),
    ("du_max", [], "scenario.nominal.du_max: expected 1 number, found 0"),
    ("anti_windup", "clamp", "controller.anti_windup: expected one of ['none', 'freeze'], found 'clamp'"),
    ("anti_windup", 1, "controller.anti_windup: expected one of ['none', 'freeze'], found 1"),
]


@pytest.mark.parametrize(("key", "value", "message"), BAD, ids=[f"{b[0]}={b[1]!r}" for b in BAD])
def test_bad_limits(paper_artifacts, key, value, message):
    """One message, the same from a spec and from an override."""
    from smcgen.core._toml import read_toml
    from smcgen.model.spec import parse_spec

    raw = read_toml(PAPER_SPEC)
    (raw["controller"] if key == "anti_windup" else raw["scenario"]["nominal"])[key] = value
    with pytest.raises(SpecError) as spec_err:
        parse_spec(raw)
    okey = key if key == "anti_windup" else f"scenario.{key}"
    with pytest.raises(SpecError) as gate_err:
        paper_artifacts.resolve("adaptive", "nominal", {okey: value})
    assert str(spec_err.value) == str(gate_err.value) == message


def test_bad_limit_on_the_command_line(tmp_path):
    r = smcgen_run(
        [sys.executable, "-m", "smcgen", "simulate", str(PAPER_SPEC), "--set", "scenario.u_max=[0]",
         "--artifacts", str(tmp_path / "a"), "-o", str(tmp_path / "o")],
        capture_output=True, text=True, cwd=ROOT, check=False,
    )  # fmt: skip
    # the key is checked before a generation, the number once, by the gate (after the folder is made current)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1] == (
        "smcgen: error: scenario.nominal.u_max[0]: expected a positive number, found 0"
    )
    assert not (tmp_path / "o").exists()
