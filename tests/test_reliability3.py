"""Reliability, third pass (issue 27): each root cause closed, shown by the case that found it."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from conftest import PAPER_SPEC


def _unsorted_spec(tmp_path: Path) -> Path:
    """The paper spec with its plant parameters in an order that is not sorted (c, a, b)."""
    text = PAPER_SPEC.read_text()
    assert "parameters = { a = 5, b = 3, c = 0.1 }" in text
    spec = tmp_path / "unsorted.toml"
    spec.write_text(text.replace("parameters = { a = 5, b = 3, c = 0.1 }", "parameters = { c = 0.1, a = 5, b = 3 }"))
    return spec


def test_a_folder_of_another_machine_with_unsorted_parameters_is_trusted(tmp_path) -> None:
    """Cause 10: the manifest sorts its keys; regenerating must give the spec's own parameter order (the C)."""
    from smcgen.artifacts.manifest import read_manifest
    from smcgen.build.pipeline import generate

    folder = generate(_unsorted_spec(tmp_path), tmp_path / "art", quiet=True)
    man = read_manifest(folder)
    assert [e.name for e in man.parameters if e.name.startswith("plant.")] == ["plant.c", "plant.a", "plant.b"]
    assert list(man.spec["plant"]["parameters"]) == ["c", "a", "b"]
    code = (
        "from smcgen.build.provenance import provenance\n"
        f"ok, detail = provenance({str(folder)!r})\n"
        "assert ok and 'regenerated from its spec content' in detail, detail\n"
    )
    fresh = {"SMCGEN_CACHE": str(tmp_path / "other-cache"), "SMCGEN_GENERATIONS": str(tmp_path / "other-gen")}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=False, timeout=600,
        env={**os.environ, **fresh},
    )  # fmt: skip
    assert out.returncode == 0, out.stderr


def test_key_order_round_trip() -> None:
    import json

    from smcgen.artifacts.manifest import key_order, restore_key_order

    raw = {"z": 1, "plant": {"parameters": {"c": 1, "a": 2}, "states": ["x"]}, "scenario": {"b": {"x0": [1]}, "a": {}}}
    back = restore_key_order(json.loads(json.dumps(raw, sort_keys=True)), json.loads(json.dumps(key_order(raw))))
    assert json.dumps(back) == json.dumps(raw)
    assert restore_key_order({"b": 1, "a": 2}, None) == {"b": 1, "a": 2}  # nothing recorded: as read


def test_sign_in_an_x2_equation_goes_to_f_as_the_docs_say(tmp_path) -> None:
    """Cause 11: d/dx sign(x) at 0 is taken as 0 (the warning's word), the term in f(x) whole; verify agrees."""
    import sympy as sp

    from smcgen.derivation.design import derive
    from smcgen.model.spec import load_spec
    from smcgen.verify import run_checks

    spec = tmp_path / "coulomb.toml"
    text = PAPER_SPEC.read_text().replace('name = "plasma_torch"', 'name = "coulomb"')
    spec.write_text(text.replace("- x**3 + u + w", "- x**3 + 0.5*sign(x) + u + w"))
    d = derive(load_spec(spec))
    assert not d.rf.A21.has(sp.DiracDelta) and d.rf.f.has(sp.sign)
    checks = {c.name: c for c in run_checks(d)}
    assert checks["regular_form_1_2"].passed, checks["regular_form_1_2"].detail


def test_a_summary_names_its_trajectory(paper_artifacts, tmp_path) -> None:
    """Cause 4: the pair is written under the folder's lock and the summary carries the table's SHA-256."""
    import hashlib
    import json

    from smcgen.engines.simulator import simulate, write_results

    out = write_results(simulate(paper_artifacts, overrides={"scenario.t_final": 0.05}), tmp_path / "r")
    summary = json.loads((out / "summary.json").read_text())
    digest = hashlib.sha256((out / "trajectory.csv").read_bytes()).hexdigest()
    assert summary["trajectory"] == {"file": "trajectory.csv", "sha256": digest}


def test_sigterm_ends_the_command_cleanly(tmp_path) -> None:
    """Cause 5/11: SIGTERM becomes an exception in the main thread: exit 143, no temporary file, no child left."""
    import signal
    import time

    spec = tmp_path / "spec.toml"
    spec.write_text(PAPER_SPEC.read_text())
    proc = subprocess.Popen(
        [sys.executable, "-m", "smcgen", "simulate", str(spec), "-o", str(tmp_path / "out"), "--repeat", "100000",
         "--set", "scenario.t_final=0.5"],
        cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not (tmp_path / "generated" / "plasma_torch" / "manifest.json").exists():
        time.sleep(0.2)
    time.sleep(1.0)  # in the run's repeats
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM)" in err and "Traceback" not in err
    assert not list(tmp_path.rglob("*.tmp"))


def test_export_of_a_scenario_with_a_plant_that_is_not_the_model(tmp_path) -> None:
    """The export carries CONTRACT 5.8 (it refused it before): the controller is the model's, unchanged, and
    export.json says which plant the closed loops simulate (tests/test_export_true_plant.py checks them)."""
    import json

    from smcgen.apps.export import export_controller as export
    from smcgen.build.pipeline import generate
    from smcgen.build.provenance import open_artifacts

    text = PAPER_SPEC.read_text() + (
        '\n[scenario.lagged]\nt_final = 1.0\ndt = 0.001\nx0 = [0.4, 0.2, 0.2]\ndisturbance = ["0"]\ndelay = 2\n'
    )
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    art = open_artifacts(generate(spec, tmp_path / "art", quiet=True))
    lagged = export(art, tmp_path / "out", scenario="lagged")
    nominal = export(art, tmp_path / "nominal", scenario="nominal")
    rec = json.loads((lagged / "export.json").read_text())
    assert rec["plant"] == {"true_plant": {}, "delay": 2, "actuator_tau": None}
    assert "plant" not in json.loads((nominal / "export.json").read_text())
    name = "plasma_torch_adaptive_casadi.c"
    assert (lagged / name).read_bytes() == (nominal / name).read_bytes()  # the same controller
