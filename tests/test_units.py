"""``[plant] units`` (issue 22): validated by the spec's rules, carried to summary.json, simulate's printout,
the plots, sweep.json and ``smcgen analyze``; never to the CSV header (CONTRACT.md section 4) or the generated
code."""

from __future__ import annotations

import json
import sys

import pytest

from conftest import ROOT, needs_cc, smcgen_run
from smcgen.core.errors import SpecError
from smcgen.core.rules import plant_units
from smcgen.model.spec import parse_spec

MOTOR = ROOT / "tests" / "specs" / "motor_pendulum.toml"
UNITS = 'units = { theta = "rad", omega = "rad/s", alpha = "rad/s^2", V = "V", J = "kg m^2" }'


def _motor(units: str | None = UNITS, t_final: float = 2.0) -> str:
    text = MOTOR.read_text().replace("t_final = 10.0", f"t_final = {t_final}")
    return text.replace("scales = [1.0, 5.0, 20.0]", "scales = [1.0, 5.0, 20.0]\n" + units) if units else text


def _parse(text: str):
    import tomllib

    return parse_spec(tomllib.loads(text), source="motor.toml")


def test_units_parse_and_are_optional():
    assert _parse(_motor(None)).name == "motor_pendulum"
    raw = {"units": {"theta": "rad", "V": " V "}}
    assert plant_units(raw, ["theta", "omega", "V"]) == {"theta": "rad", "V": "V"}
    assert plant_units({}, ["theta"]) is None
    _parse(_motor())  # states, inputs and parameters may have units; not every name needs one


@pytest.mark.parametrize(
    ("units", "message"),
    [
        ('units = { thetaa = "rad" }', r"plant\.units\.thetaa: not a name of the plant \(did you mean 'theta'\?\)"),
        ("units = { theta = 1 }", r'plant\.units\.theta: expected a unit string such as "rad/s", found'),
        ('units = ["rad"]', r"plant\.units: expected a table of unit strings by name"),
        ('units = { theta = "" }', r"plant\.units\.theta: expected a non-empty unit of at most 32"),
        ('units = { theta = "r\\nad" }', r"plant\.units\.theta: expected a non-empty unit"),
    ],
)
def test_bad_units_are_one_message(units, message):
    with pytest.raises(SpecError, match=message):
        _parse(_motor(units))


def test_bad_units_exit_2_from_the_cli(tmp_path):
    spec = tmp_path / "motor.toml"
    spec.write_text(_motor('units = { theta = ["rad"] }'))
    out = smcgen_run([sys.executable, "-m", "smcgen", "verify", str(spec)], capture_output=True, text=True)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "plant.units.theta" in out.stderr
    assert "Traceback" not in out.stderr


@needs_cc
def test_units_reach_summary_printout_plots_and_analyze(tmp_path):
    from smcgen.apps.plot import inputs_figure, load_result, states_figure

    spec = tmp_path / "motor.toml"
    spec.write_text(_motor())
    run = [sys.executable, "-m", "smcgen"]
    out = smcgen_run([*run, "simulate", str(spec), "-o", str(tmp_path / "r")], capture_output=True, text=True,
                         cwd=tmp_path)  # fmt: skip
    assert out.returncode == 0, out.stderr
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["units"] == {"theta": "rad", "omega": "rad/s", "alpha": "rad/s^2", "V": "V", "J": "kg m^2"}
    line = next(ln for ln in out.stdout.splitlines() if "final state" in ln)
    assert " rad," in line and " rad/s," in line and " rad/s^2;" in line
    # the CSV header stays the contract's
    assert (tmp_path / "r" / "trajectory.csv").read_text().splitlines()[0].startswith("t,theta,omega,alpha,u1,")
    data = load_result(tmp_path / "r")
    assert [ax.get_ylabel() for ax in states_figure(data).axes] == ["theta [rad]", "omega [rad/s]", "alpha [rad/s^2]"]
    assert inputs_figure(data).axes[0].get_ylabel() == "V [V]"
    # analyze: the units in the report, the Bode plot's legend and the DC gains
    a = smcgen_run([*run, "analyze", str(spec), "-o", str(tmp_path / "a")], capture_output=True, text=True,
                       cwd=tmp_path)  # fmt: skip
    assert a.returncode == 0, a.stderr
    rep = json.loads((tmp_path / "a" / "analyze.json").read_text())
    assert rep["units"]["theta"] == "rad"
    assert rep["equivalent_loop_bode"]["dc_gain_units"] == [["rad per rad/s^2"], ["rad/s per rad/s^2"]]
    md = (tmp_path / "a" / "analyze.md").read_text()
    assert "rad per rad/s^2" in md and "theta [rad]" in md


def test_units_leave_the_generated_code_alone():
    """The key is no part of the design: the generated functions of a spec with units are those of the spec
    without (only the spec's own text, and so its hash, differ)."""
    from smcgen.derivation.design import derive
    from smcgen.emit.codegen import build_functions

    a, b = build_functions(derive(_parse(_motor()))), build_functions(derive(_parse(_motor(None))))
    assert sorted(a) == sorted(b)
    assert all(a[k].serialize() == b[k].serialize() for k in a)
