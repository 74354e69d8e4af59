"""A no-op ``smcgen generate`` (the artifacts current) imports none of the heavy libraries (issue 15 item 4).

``pipeline.generate`` answers from the manifest's hashes (``_current``); the process must not pay for
SymPy, SciPy, CasADi or NumPy on that path.  Checked on the modules the process has loaded, not on a time.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "derivation" / "plasma_torch.toml"
HEAVY = ("sympy", "scipy", "casadi", "numpy", "control")

_PROBE = """
import json, runpy, sys
HEAVY = sys.argv[3]
sys.argv = ["smcgen", "generate", sys.argv[1], "-o", sys.argv[2]]
try:
    runpy.run_module("smcgen", run_name="__main__")
except SystemExit as exc:
    code = exc.code
else:
    code = 0
heavy = sorted({m.split(".")[0] for m in sys.modules} & set(HEAVY.split(",")))
print(json.dumps({"code": code, "heavy": heavy}))
"""


def test_noop_generate_imports_no_heavy_library(tmp_path: Path) -> None:
    from smcgen.runtime.loader import trust

    art = tmp_path / "plasma_torch"
    shutil.copytree(ROOT / "generated" / "plasma_torch", art)
    env = dict(os.environ, SMCGEN_CACHE=str(tmp_path / "cache"))
    old = os.environ.get("SMCGEN_CACHE")
    os.environ["SMCGEN_CACHE"] = env["SMCGEN_CACHE"]
    try:
        trust(art)  # the committed artifacts, trusted on this (test) machine as they are: no regeneration
    finally:
        if old is None:
            os.environ.pop("SMCGEN_CACHE", None)
        else:
            os.environ["SMCGEN_CACHE"] = old
    before = {p.name: p.read_bytes() for p in art.iterdir()}
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE, str(SPEC), str(art), ",".join(HEAVY)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["code"] in (0, None), proc.stderr
    assert "is current" in proc.stderr, proc.stderr  # the no-op path, not a regeneration
    assert out["heavy"] == [], f"a no-op generate imported {out['heavy']}"
    assert {p.name: p.read_bytes() for p in art.iterdir()} == before


def test_a_spec_without_its_tables_is_refused_before_casadi_is_imported(tmp_path: Path) -> None:
    """``generate`` reads the spec before it imports the code generation (CasADi) and the derivation.

    (The spec's expressions are checked with CasADi's own arithmetic, so a spec refused for an
    expression has imported it; one refused for its structure has not.)"""
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n')
    proc = subprocess.run(
        [sys.executable, "-c", _PROBE, str(bad), str(tmp_path / "out"), "casadi"],
        capture_output=True,
        text=True,
        env=dict(os.environ, SMCGEN_CACHE=str(tmp_path / "cache")),
        timeout=120,
    )
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["code"] == 2, proc.stderr
    assert "missing required key" in proc.stderr, proc.stderr
    assert out["heavy"] == [], "a spec refused for its structure imported CasADi"
    assert not (tmp_path / "out").exists()
