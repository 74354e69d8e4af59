"""An artifact folder belongs to its spec file (issue 22): another file with the same name is refused."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from conftest import ROOT, needs_cc, smcgen_cli

pytestmark = needs_cc

SPEC = ROOT / "tests" / "specs" / "pendulum.toml"


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``smcgen ARGS`` in this process (the exit status, stdout and stderr a process would give)."""
    return smcgen_cli(*args, cwd=cwd)


def test_same_name_other_file_is_refused_with_the_fix(tmp_path):
    text = SPEC.read_text().replace("t_final = 4.0", "t_final = 0.5")
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(text)
    b.write_text(text.replace("mu = 30", "mu = 31"))
    assert "mu = 31" in b.read_text()
    first = _cli("simulate", str(a), "-o", str(tmp_path / "ra"), cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    folder = tmp_path / "generated" / "pendulum"
    rec = json.loads((folder / ".source.json").read_text())
    assert (folder / rec["spec"]).resolve() == a.resolve()
    before = (folder / "manifest.json").read_bytes()
    # b.toml, the same name: refused (exit 2), the folder untouched, the fix named
    second = _cli("simulate", str(b), "-o", str(tmp_path / "rb"), cwd=tmp_path)
    assert second.returncode == 2, second.stderr
    assert "another spec file with the same name" in second.stderr and "--artifacts DIR" in second.stderr
    assert "Traceback" not in second.stderr
    assert (folder / "manifest.json").read_bytes() == before and not (tmp_path / "rb").exists()
    gen = _cli("generate", str(b), cwd=tmp_path)
    assert gen.returncode == 2 and "--artifacts DIR" in gen.stderr
    # with a folder of its own it runs
    third = _cli("simulate", str(b), "--artifacts", str(tmp_path / "art_b"), "-o", str(tmp_path / "rb"), cwd=tmp_path)
    assert third.returncode == 0, third.stderr
    # a.toml changed: its own folder is regenerated as before
    a.write_text(text.replace("mu = 30", "mu = 29"))
    again = _cli("simulate", str(a), "-o", str(tmp_path / "ra"), cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert (folder / "manifest.json").read_bytes() != before
