"""The notebooks: committed executed, with outputs; CI re-executes them (nbclient, in a scratch folder).

The committed outputs are what a reader sees on the repository page, so they must be there: every
code cell executed in order, no error, the equations (LaTeX) and the figure (PNG) present. The
fresh run must still work from a folder far from the checkout (the specs come from the package)
and produce the same kinds of output, cell by cell, as the committed one; otherwise re-execute.

Keeping them current: from the repository root,

    python tests/test_notebooks.py

executes every notebook of notebooks/ with the same client and writes it back with its outputs.
"""

from __future__ import annotations

import fnmatch
import tempfile
import tomllib
from pathlib import Path
from typing import Any

import nbformat
import pytest
from nbclient import NotebookClient

from conftest import ROOT, needs_cc

NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
#: the specs the notebooks read from the package, and their sources in derivation/
PACKAGED_SPECS = {
    ROOT / "src" / "smcgen" / "apps" / "paper" / "plasma_torch.toml": ROOT / "derivation" / "plasma_torch.toml",
    ROOT / "src" / "smcgen" / "apps" / "specs" / "duffing2.toml": ROOT / "derivation" / "duffing2.toml",
    ROOT / "src" / "smcgen" / "apps" / "specs" / "two_link_arm.toml": ROOT / "derivation" / "two_link_arm.toml",
}
TIMEOUT = 300


def execute(path: Path, cwd: Path) -> Any:
    """The notebook at ``path`` executed top to bottom in ``cwd`` (raises on the first failing cell)."""
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(
        nb, timeout=TIMEOUT, kernel_name="python3", record_timing=False, resources={"metadata": {"path": str(cwd)}}
    )
    client.execute()
    return nb


def kinds(cell: Any) -> list[tuple[str, ...]]:
    """The kinds of a code cell's outputs, streams left out (warnings may differ between machines)."""
    out = []
    for o in cell.get("outputs", []):
        if o.output_type in ("display_data", "execute_result"):
            out.append((o.output_type, *sorted(o.data)))
        elif o.output_type == "error":
            out.append(("error", o.ename))
    return out


def test_the_notebooks_exist():
    assert [p.name for p in NOTEBOOKS] == [
        "01_paper_derivation.ipynb",
        "02_change_the_plant.ipynb",
        "03_two_link_arm.ipynb",
        "04_motor_pendulum_output.ipynb",
    ]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_committed_executed_with_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    counts = [c.execution_count for c in code]
    assert counts == list(range(1, len(code) + 1)), f"{path.name}: not executed top to bottom ({counts}); re-execute"
    assert all(c.outputs for c in code[1:]), f"{path.name}: a code cell without output; re-execute"
    mimes = {m for c in code for o in c.outputs if o.output_type == "display_data" for m in o.data}
    assert "text/latex" in mimes, f"{path.name}: no equations in the committed outputs"
    assert not [o for c in code for o in c.outputs if o.output_type == "error"], f"{path.name}: an error output"
    text = "".join(c.source for c in code)
    assert "matplotlib.use" not in text and "derivation/" not in text  # the inline backend, the packaged specs
    if not path.name.startswith("01"):
        assert "image/png" in mimes, f"{path.name}: no inline figure in the committed outputs"


def test_the_laws_are_printed_term_by_term_with_one_based_indices():
    nb = nbformat.read(ROOT / "notebooks" / "01_paper_derivation.ipynb", as_version=4)
    latex = "".join(
        o.data.get("text/latex", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs if "data" in o
    )
    for k in range(1, 6):
        assert f"T_{k} = " in latex
    assert "F_{11}" in latex and "P_{12}" in latex and r"\gamma_{1}" in latex and r"\sigma_{1}" in latex
    assert r"\int_0^t}\operatorname{sig}(s_{1})^{\frac{5}{3}}" in latex  # I as the integral of sig(s)^(a/b)
    assert "F_{00}" not in latex and "I_{0}" not in latex and "_0_" not in latex


@pytest.mark.parametrize("packaged", list(PACKAGED_SPECS), ids=lambda p: p.name)
def test_packaged_specs_are_byte_identical_copies(packaged):
    assert packaged.read_bytes() == PACKAGED_SPECS[packaged].read_bytes(), f"copy {PACKAGED_SPECS[packaged]}"
    data = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    shipped = [
        (package, pattern)
        for package, patterns in data.items()
        for pattern in patterns
        if packaged.is_relative_to(ROOT / "src" / Path(*package.split(".")))
        and fnmatch.fnmatch(packaged.relative_to(ROOT / "src" / Path(*package.split("."))).as_posix(), pattern)
    ]
    assert shipped, f"{packaged} is not package data in pyproject.toml"


@pytest.mark.parametrize(
    "path",
    [pytest.param(p, marks=[] if p.name.startswith("01") else [needs_cc]) for p in NOTEBOOKS],
    ids=lambda p: p.stem,
)
def test_notebook_runs_and_its_outputs_are_current(path, tmp_path):
    """01 derives and checks only; 02 and 03 also generate, compile and simulate (need a C compiler)."""
    fresh = execute(path, tmp_path)  # a scratch folder: the specs come from the package
    committed = nbformat.read(path, as_version=4)
    code_fresh = [c for c in fresh.cells if c.cell_type == "code"]
    code_committed = [c for c in committed.cells if c.cell_type == "code"]
    assert not [o for c in code_fresh for o in c.outputs if o.output_type == "error"]
    for i, (a, b) in enumerate(zip(code_fresh, code_committed, strict=True)):
        assert kinds(a) == kinds(b), (
            f"{path.name}, code cell {i + 1}: the committed outputs are stale; run `python tests/test_notebooks.py`"
        )


def main() -> int:
    """Execute every notebook and write it back with its outputs (``python tests/test_notebooks.py``)."""
    with tempfile.TemporaryDirectory(prefix="smcgen-notebooks-") as cwd:
        for path in NOTEBOOKS:
            nb = execute(path, Path(cwd))
            nbformat.validate(nb)
            nbformat.write(nb, path)
            print(f"executed and wrote {path.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
