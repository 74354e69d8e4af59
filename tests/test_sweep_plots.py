"""Sweep figures of each metric against each varied variable (issue 22): ``sweep_vs_<variable>.png``, a marker
per verdict, axes named and with the units of ``[plant] units`` where known; from a hand-made runs.csv and
from ``smcgen sweep --plot``."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

from conftest import ROOT, smcgen_run
from smcgen.apps import plot as P

#: the verdict colours of the scatter (CONTRACT.md 5.9)
GREEN, ORANGE = (0.17254901960784313, 0.6274509803921569, 0.17254901960784313), (1.0, 0.4980392156862745, 0.0549)


def _sweep(folder: Path, summary: dict | None = None) -> Path:
    folder.mkdir(parents=True)
    header = ["run", "true_plant.J", "mu", "x0_th", "noise_seed", "status", "verdict", "reach_time", "iae",
              "peak_abs_u", "final_state_th", "final_state_om"]  # fmt: skip
    rng = np.random.default_rng(3)
    with (folder / "runs.csv").open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        for i in range(30):
            J = 0.01 + 0.001 * i
            ok = i != 7
            verdict = "" if not ok else "settled" if J < 0.025 else "not settled"
            w.writerow([i, repr(J), "150", repr(float(rng.uniform(0.3, 0.5))), i, "ok" if ok else "refused: mu",
                        verdict, repr(0.1 + J) if ok else "", repr(10 * J) if ok else "", "3.5" if ok else "",
                        repr(J / 10) if ok else "", "0.0" if ok else ""])  # fmt: skip
    if summary is not None:
        (folder / "sweep.json").write_text(json.dumps(summary))
    return folder


def test_varied_columns_are_the_inputs_that_vary(tmp_path):
    data = P.load_sweep(_sweep(tmp_path / "s"))
    # mu is constant, noise_seed is an identifier, the metrics are results: J and x0_th vary
    assert P.varied_columns(data) == ["true_plant.J", "x0_th"]


def test_scatter_marks_verdicts_and_labels_units(tmp_path):
    units = {"th": "rad", "om": "rad/s", "V": "V", "J": "kg m^2"}
    folder = _sweep(tmp_path / "s", {"states": ["th", "om"], "inputs": ["V"], "units": units})
    data = P.load_sweep(folder)
    fig = P.scatter_figure(data, "true_plant.J")
    assert fig is not None
    labels = [(ax.get_xlabel(), ax.get_ylabel()) for ax in fig.axes]
    assert {x for x, _ in labels} == {"true_plant.J [kg m^2]"}
    # in SWEEP_METRICS order, then each state's final value; iae has no unit: rad and rad/s do not add up
    assert [y for _, y in labels] == ["iae", "peak_abs_u [V]", "reach_time [s]", "final_state_th [rad]",
                                      "final_state_om [rad/s]"]  # fmt: skip
    # one collection per verdict, with its count; the refused run (no metrics) is left out and said so
    ax = fig.axes[0]
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == ["settled (14)", "not settled (15)"]
    xs = {c.get_label(): np.asarray(c.get_offsets())[:, 0] for c in ax.collections}
    assert xs["settled (14)"].max() < 0.0245 < xs["not settled (15)"].min()
    assert "1 runs without a value" in ax.get_title()
    assert np.allclose(ax.collections[0].get_facecolor()[0][:3], GREEN, atol=1e-3)
    assert np.allclose(ax.collections[1].get_facecolor()[0][:3], ORANGE, atol=1e-3)
    paths = P.plot_sweep(folder)
    assert {p.name for p in paths} >= {"sweep_vs_true_plant.J.png", "sweep_vs_x0_th.png"}
    assert all(p.stat().st_size > 5000 for p in paths)


def test_units_of_columns():
    units = {"th": "rad", "om": "rad/s", "V": "V", "J": "kg m^2"}
    states, inputs = ["th", "om"], ["V"]
    got = {c: P.unit_of(c, units, states, inputs) for c in (
        "x0_om", "true_plant.J", "plant.J", "J", "scenario.u_max_1", "scenario.du_max_1", "scenario.actuator_tau_1",
        "scenario.delay", "disturbance_amplitude", "control_energy", "max_abs_sigma_after_switch", "mu", "iae")}  # fmt: skip
    assert got == {
        "x0_om": "rad/s", "true_plant.J": "kg m^2", "plant.J": "kg m^2", "J": "kg m^2", "scenario.u_max_1": "V",
        "scenario.du_max_1": "V per sample", "scenario.actuator_tau_1": "s", "scenario.delay": "samples",
        "disturbance_amplitude": "factor", "control_energy": "V²·s", "max_abs_sigma_after_switch": "rad/s",
        "mu": None, "iae": None,  # the states' units differ: no unit for their sum
    }  # fmt: skip
    assert P.unit_of("iae", {"a": "m", "b": "m"}, ["a", "b"], ["u"]) == "m·s"
    assert P.unit_of("ise", {"a": "m/s", "b": "m/s"}, ["a", "b"], ["u"]) == "(m/s)²·s"


def test_sweep_cli_plot_writes_the_scatter(paper_artifacts, tmp_path):
    spec = tmp_path / "plasma_torch.toml"
    spec.write_text((ROOT / "derivation" / "plasma_torch.toml").read_text().replace("t_final = 20.0", "t_final = 1.0"))
    out = smcgen_run([sys.executable, "-m", "smcgen", "sweep", str(spec), "--artifacts",
                          str(paper_artifacts.folder), "--samples", "6", "--vary", "true_plant.c=0:3", "--vary", "mu=100:200",
                          "--workers", "1", "--no-progress", "--plot", "-o", str(tmp_path / "sw")],
                         capture_output=True, text=True, cwd=tmp_path)  # fmt: skip
    assert out.returncode == 0, out.stderr
    figs = sorted(p.name for p in (tmp_path / "sw" / "figures").iterdir())
    assert figs == ["sweep_metrics.png", "sweep_status.png", "sweep_vs_mu.png", "sweep_vs_true_plant.c.png"]
    assert "figures: " in out.stdout
    sw = json.loads((tmp_path / "sw" / "sweep.json").read_text())
    assert sw["states"] == ["x", "y", "z"] and sw["inputs"] == ["u"] and "units" not in sw


def test_sweep_columns_are_named_as_the_spec_names():
    """Entries of per-input and per-disturbance vectors are named by the spec's inputs and disturbances."""
    from smcgen.apps.sweep import _columns, _row

    names = {"inputs": ["V", "I"], "disturbances": ["w1", "w2"]}
    run = {"x0": [0.1, 0.2, 0.3, 0.4], "overrides": {"scenario.u_max": [5.0, 6.0], "gamma": [0.1, 0.2], "mu": 3},
           "disturbance_amplitude": [1.1, 0.9]}  # fmt: skip
    states = ["th", "om", "a", "b"]
    cols = _columns([run], ["iae", "final_state"], states, names)
    assert cols == ["x0_th", "x0_om", "x0_a", "x0_b", "scenario.u_max_V", "scenario.u_max_I", "gamma_1", "gamma_2",
                    "mu", "disturbance_amplitude_w1", "disturbance_amplitude_w2", "iae", "final_state_th",
                    "final_state_om", "final_state_a", "final_state_b"]  # fmt: skip
    assert _row(run, {"run": 0, "iae": 1.0}, states, names)["scenario.u_max_I"] == 6.0
    # without the names (the Python API as before): numbered from 1
    assert "scenario.u_max_2" in _columns([run], ["iae"], states)
    assert P.unit_of("scenario.u_max_I", {"I": "A"}, states, names["inputs"]) == "A"
