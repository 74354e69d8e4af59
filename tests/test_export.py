"""``smcgen export``: standalone C that compiles strictly and computes what the Python controller computes."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import PAPER_SPEC, ROOT, needs_cc, smcgen_run
from smcgen.apps.export import STRICT_FLAGS, SUPPRESSIONS, export_controller
from smcgen.engines.simulator import band_limited_noise, simulate

pytestmark = needs_cc
CC = shutil.which(os.environ.get("CC", "cc")) or "cc"


def _build(folder: Path, prefix: str, flags=(*STRICT_FLAGS, *SUPPRESSIONS)) -> subprocess.CompletedProcess:
    return subprocess.run(
        [CC, *flags, "-O2", f"{prefix}.c", f"{prefix}_casadi.c", "example_main.c", "-lm", "-o", "controller"],
        cwd=folder,
        capture_output=True,
        text=True,
        check=False,
    )


def _run(folder: Path, y: np.ndarray) -> np.ndarray:
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in y) + "\n"
    out = subprocess.run([str(folder / "controller")], input=text, capture_output=True, text=True, check=True)
    return np.loadtxt(out.stdout.splitlines(), ndmin=2)


def _python_controller(art, law, y):
    """The Python controller (the compiled CasADi function of the artifacts) on the same inputs."""
    ctrl = art.controller_for(law)  # barrier: the adaptive law's function from mode_0 = 1
    p = art.parameter_vector()
    xc = art.initial_controller_state(law)
    rows = []
    for yk in y:
        u, xc, log = ctrl(yk, xc, p, art.scenario()["dt"])
        rows.append(np.concatenate([np.asarray(u).ravel(), np.asarray(log).ravel()]))
        xc = np.asarray(xc).ravel()
    return np.array(rows)


@pytest.mark.parametrize("law", ["adaptive", "fixed", "reference", "barrier"])
def test_export_compiles_strictly_and_matches_the_simulation(paper_artifacts, tmp_path, law):
    out = export_controller(paper_artifacts, tmp_path / law, law)
    P = f"plasma_torch_{law}"
    res = _build(out, P)
    assert res.returncode == 0, res.stderr
    assert res.stderr == ""
    # recorded inputs: the measurements y_k = x_k + n_k of the noisy abrupt scenario (4000 samples)
    sim = simulate(paper_artifacts, "noise_abrupt", law)
    nz = band_limited_noise(20000, 3, 1e-3, 1e-4, 0.01, seed=1)
    y = (sim.x + nz)[:4000]
    got = _run(out, y)
    m = 1
    want_sim = np.column_stack([sim.u, sim.u, sim.s, sim.sigma, sim.vhat, sim.mode, sim.guard, sim.switched])[:4000]
    assert got.shape == want_sim.shape
    assert np.array_equal(got, want_sim)  # the same generated arithmetic: the same bits
    want_py = _python_controller(paper_artifacts, law, y)
    np.testing.assert_array_equal(got[:, :m], want_py[:, :m])
    np.testing.assert_array_equal(got, want_py)


def test_each_listed_suppression_is_needed_and_enough(paper_artifacts, tmp_path):
    out = export_controller(paper_artifacts, tmp_path / "e", "adaptive")
    bare = _build(out, "plasma_torch_adaptive", flags=STRICT_FLAGS)
    assert bare.returncode != 0
    named = set(re.findall(r"\[-Werror=([a-z0-9-]+)\]", bare.stderr))
    assert {f"-Wno-{w}" for w in named} == set(SUPPRESSIONS)
    # the wrapper and the example compile without any suppression
    for src in ("plasma_torch_adaptive.c", "example_main.c"):
        r = subprocess.run(
            [CC, *STRICT_FLAGS, "-c", src, "-o", os.devnull], cwd=out, capture_output=True, text=True, check=False
        )
        assert r.returncode == 0, r.stderr


def test_no_heap_and_no_casadi_runtime(paper_artifacts, tmp_path):
    out = export_controller(paper_artifacts, tmp_path / "e", "adaptive")
    for f in out.glob("*.[ch]"):
        text = f.read_text()
        assert not re.search(r"\b(malloc|calloc|realloc|free)\s*\(", text), f.name
        assert "#include <casadi" not in text and "casadi/casadi" not in text, f.name
    record = json.loads((out / "export.json").read_text())
    assert record["suppressions"] == SUPPRESSIONS and record["law"] == "adaptive"
    assert record["spec_hash"] == paper_artifacts.manifest["spec_hash"]
    mu = next(e for e in record["parameters"] if e["name"] == "mu")
    assert mu["value"] == [150.0]
    assert f"#define PLASMA_TORCH_ADAPTIVE_P_mu {mu['offset']}" in (out / "plasma_torch_adaptive.h").read_text()


def test_parameters_can_be_changed_at_run_time(paper_artifacts, tmp_path):
    """A gain written into c.p by the user's code changes u exactly as an override does in Python."""
    out = export_controller(paper_artifacts, tmp_path / "e", "fixed")
    off = next(e["offset"] for e in paper_artifacts.manifest["parameters"] if e["name"] == "mu")
    main = (
        (out / "example_main.c")
        .read_text()
        .replace("plasma_torch_fixed_init(&ctrl);", f"plasma_torch_fixed_init(&ctrl);\n    ctrl.p[{off}] = 100.0;")
    )
    (out / "example_main.c").write_text(main)
    assert _build(out, "plasma_torch_fixed").returncode == 0
    y = np.array([[0.4, 0.2, 0.2], [0.35, 0.1, -0.3]])
    got = _run(out, y)
    sim = simulate(paper_artifacts, "nominal", "fixed", overrides={"mu": 100.0}, x0=y[0])
    assert got[0, 0] == sim.u[0, 0]


def test_two_input_plant(tmp_path):
    from smcgen.build.pipeline import generate
    from smcgen.runtime.loader import load_artifacts

    spec = ROOT / "tests" / "specs" / "coupled4.toml"
    generate(spec, tmp_path / "art", quiet=True)
    art = load_artifacts(tmp_path / "art")
    out = export_controller(art, tmp_path / "e", "adaptive")
    assert _build(out, "coupled4_adaptive").returncode == 0
    sim = simulate(art, "nominal", "adaptive")
    got = _run(out, sim.x[:1500])
    want = np.column_stack([sim.u, sim.u, sim.s, sim.sigma, sim.vhat, sim.mode, sim.guard, sim.switched])[:1500]
    assert np.array_equal(got, want)


def test_cli_export(tmp_path, paper_artifacts):
    res = smcgen_run(
        [
            sys.executable,
            "-m",
            "smcgen",
            "export",
            str(PAPER_SPEC),
            "--law",
            "adaptive",
            "--artifacts",
            str(paper_artifacts.folder),
            "-o",
            str(tmp_path / "x"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in (tmp_path / "x").iterdir()) == [
        "example_main.c",
        "export.json",
        "plasma_torch_adaptive.c",
        "plasma_torch_adaptive.h",
        "plasma_torch_adaptive_casadi.c",
        "plasma_torch_adaptive_casadi.h",
    ]
    bad = smcgen_run(
        [
            sys.executable,
            "-m",
            "smcgen",
            "export",
            str(PAPER_SPEC),
            "--scenario",
            "nope",
            "--artifacts",
            str(paper_artifacts.folder),
            "-o",
            str(tmp_path / "y"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert bad.returncode == 2 and "no scenario named 'nope'" in bad.stderr and "Traceback" not in bad.stderr
    assert not (tmp_path / "y").exists()
