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
    from smcgen.manifest import read_manifest
    from smcgen.pipeline import generate

    folder = generate(_unsorted_spec(tmp_path), tmp_path / "art", quiet=True)
    man = read_manifest(folder)
    assert [e.name for e in man.parameters if e.name.startswith("plant.")] == ["plant.c", "plant.a", "plant.b"]
    assert list(man.spec["plant"]["parameters"]) == ["c", "a", "b"]
    code = (
        "from smcgen.provenance import provenance\n"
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

    from smcgen.manifest import key_order, restore_key_order

    raw = {"z": 1, "plant": {"parameters": {"c": 1, "a": 2}, "states": ["x"]}, "scenario": {"b": {"x0": [1]}, "a": {}}}
    back = restore_key_order(json.loads(json.dumps(raw, sort_keys=True)), json.loads(json.dumps(key_order(raw))))
    assert json.dumps(back) == json.dumps(raw)
    assert restore_key_order({"b": 1, "a": 2}, None) == {"b": 1, "a": 2}  # nothing recorded: as read
