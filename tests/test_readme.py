"""The README's Python API example runs as written (in a scratch folder, not the repository)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys

from conftest import PAPER_SPEC, ROOT, needs_cc


@needs_cc
def test_readme_python_example_runs(tmp_path):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "README.md has no python example"
    (tmp_path / "derivation").mkdir()
    shutil.copy(PAPER_SPEC, tmp_path / "derivation" / PAPER_SPEC.name)
    code = blocks[0] + "\nassert res.summary()['status'] == 'ok'\nprint('readme ok')\n"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert "readme ok" in out.stdout
