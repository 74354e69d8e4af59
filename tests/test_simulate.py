"""Closed-loop behaviour the theory predicts, regeneration, and the CLI contract."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import PAPER_SPEC, needs_cc, smcgen_cli
from smcgen.engines.simulator import band_limited_noise, simulate

pytestmark = needs_cc


def _cli(*args, cwd=None):
    """``smcgen ARGS`` in this process (the exit status, stdout and stderr a process would give)."""
    return smcgen_cli(*args, cwd=cwd)


def _process(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "smcgen", *map(str, args)], capture_output=True, text=True, cwd=cwd, check=False
    )


@pytest.fixture(scope="module")
def nominal(paper_artifacts):
    return simulate(paper_artifacts, "nominal", "adaptive")


def test_states_converge_to_sampling_band(nominal):
    x1 = np.linalg.norm(nominal.x[:, :2], axis=1)
    assert x1[nominal.t >= 5.0].max() < 0.01
    assert nominal.summary()["guard_events"] == 0


def test_sigma_stays_in_barrier_after_switch(nominal):
    s = nominal.summary()
    assert s["switch_time"] is not None
    assert s["max_abs_sigma_after_switch"] < 0.3


def test_reaching_phase_rate_is_14_16(nominal, paper_artifacts):
    """During reaching, sigma falls at -(vhat + mu) sgn(sigma) + w (14)-(16)."""
    sig = nominal.sigma[:, 0]
    k = np.arange(len(sig) - 1)
    reaching = (np.abs(sig[:-1]) > 0.3) & (np.sign(sig[:-1]) == np.sign(sig[1:]))
    reaching &= k < 100
    assert reaching.sum() > 10
    w = 0.2 * np.sin(1.5 * np.pi * (k + 0.5) * nominal.dt)
    predicted = -(nominal.vhat[:-1] + 150.0) * np.sign(sig[:-1]) + w
    measured = np.diff(sig) / nominal.dt
    # held-u sampling error is O(dt) relative to the 150 of mu
    np.testing.assert_allclose(measured[reaching], predicted[reaching], rtol=0.02)


def test_noise_has_stated_variance():
    nz = band_limited_noise(200_000, 3, 1e-3, 1e-4, 0.01, seed=3)
    draws = nz[::10]
    assert np.allclose(draws.var(axis=0), 1e-4 / 0.01, rtol=0.03)
    assert np.all(nz[:10] == nz[0]) and not np.all(nz[10] == nz[0])


def test_simulate_cli_writes_contract_files(tmp_path):
    out = tmp_path / "out"
    res = _cli("simulate", PAPER_SPEC, "--artifacts", tmp_path / "art", "-o", out)
    assert res.returncode == 0, res.stderr
    assert "regenerating" in res.stderr  # empty artifact folder
    header = (out / "trajectory.csv").read_text().splitlines()[0]
    assert header == "t,x,y,z,u1,s1,sigma1,vhat,mode"
    rows = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert rows.shape == (20000, 9)
    summary = json.loads((out / "summary.json").read_text())
    for key in (
        "law",
        "engine",
        "steps",
        "dt",
        "status",
        "wall_s_per_run",
        "reach_time",
        "switch_time",
        "final_state",
        "max_abs_sigma_after_switch",
        "guard_events",
        "guard_episodes",
        "iae",
        "ise",
        "control_energy",
        "control_total_variation",
    ):
        assert key in summary
    assert summary["status"] == "ok" and summary["steps"] == 20000
    # second run: artifacts are current, no regeneration
    again = _cli("simulate", PAPER_SPEC, "--artifacts", tmp_path / "art", "-o", out)
    assert again.returncode == 0 and "regenerating" not in again.stderr


def test_editing_the_spec_runs_the_new_controller(tmp_path):
    spec = tmp_path / "pt.toml"
    text = PAPER_SPEC.read_text().replace("t_final = 20.0", "t_final = 1.0")
    spec.write_text(text)
    art = tmp_path / "art"
    first = _cli("simulate", spec, "--artifacts", art, "-o", tmp_path / "a")
    assert first.returncode == 0, first.stderr
    spec.write_text(text.replace("mu = 150", "mu = 100"))
    second = _cli("simulate", spec, "--artifacts", art, "-o", tmp_path / "b")
    assert second.returncode == 0, second.stderr
    assert "regenerating" in second.stderr and "spec changed" in second.stderr
    ua = np.loadtxt(tmp_path / "a" / "trajectory.csv", delimiter=",", skiprows=1)[0, 4]
    ub = np.loadtxt(tmp_path / "b" / "trajectory.csv", delimiter=",", skiprows=1)[0, 4]
    assert ua == pytest.approx(ub - 50.0, rel=1e-9)  # u = -(... + (vhat + mu) sgn sigma), sigma > 0
    # a change of the plant structure too
    spec.write_text(text.replace("- x**3", "- 2*x**3"))
    third = _cli("simulate", spec, "--artifacts", art, "-o", tmp_path / "c")
    assert third.returncode == 0 and "regenerating" in third.stderr
    uc = np.loadtxt(tmp_path / "c" / "trajectory.csv", delimiter=",", skiprows=1)[0, 4]
    assert uc == pytest.approx(ua + 0.4**3, rel=1e-9)  # u = -(... + f): f gains -x^3, u gains +x^3


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (("mu = 150", "mu = -1"), "controller.mu"),
        (("exponent = [5, 3]                   # a/b", "exponent = [4, 3]  # a/b"), "controller.exponent"),
        (('law = "adaptive"', 'law = "pid"'), "controller.law"),
        (('x0 = [0.4, 0.2, 0.2]\ndisturbance = ["0.2', 'x0 = [0.4, 0.2]\ndisturbance = ["0.2'), "x0"),
        (("dt = 0.001", "dt = 0.0007"), "t_final"),
        (('"y", "z", "a*x', '"y + u", "z", "a*x'), "plant.dynamics[0]"),
        (('"0.2*sin(1.5*pi*t)"]', "\"__import__('os').system('x')\"]"), "disturbance"),
    ],
)
def test_invalid_spec_exit_2_and_nothing_written(tmp_path, edit, needle):
    spec = tmp_path / "bad.toml"
    text = PAPER_SPEC.read_text()
    assert edit[0] in text
    spec.write_text(text.replace(edit[0], edit[1], 1))
    res = _cli("simulate", spec, "--artifacts", tmp_path / "art", "-o", tmp_path / "out")
    assert res.returncode == 2, res.stderr
    assert needle in res.stderr and "Traceback" not in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "art").exists() and not (tmp_path / "out").exists()


def test_not_toml_and_missing_file(tmp_path):
    bad = tmp_path / "x.toml"
    bad.write_text("name = [")
    res = _process("generate", bad, "-o", tmp_path / "g")  # a real process's exit status
    assert res.returncode == 2 and "not valid TOML" in res.stderr
    res = _process("generate", tmp_path / "nope.toml")
    assert res.returncode == 2 and "no such spec file" in res.stderr
