"""Shared fixtures.  Compiled libraries go to one cache per test session."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER_SPEC = ROOT / "derivation" / "plasma_torch.toml"

if "SMCGEN_CACHE" not in os.environ:
    os.environ["SMCGEN_CACHE"] = tempfile.mkdtemp(prefix="smcgen-test-cache-")

HAS_CC = shutil.which(os.environ.get("CC", "cc")) is not None
needs_cc = pytest.mark.skipif(not HAS_CC, reason="no C compiler on this machine")


@pytest.fixture(scope="session")
def paper_spec():
    from smcgen.spec import load_spec

    return load_spec(PAPER_SPEC)


@pytest.fixture(scope="session")
def paper_design(paper_spec):
    from smcgen.design import derive

    return derive(paper_spec)


@pytest.fixture(scope="session")
def paper_artifacts(tmp_path_factory, paper_spec):
    from smcgen.pipeline import generate
    from smcgen.runtime import load_artifacts

    folder = tmp_path_factory.mktemp("paper_artifacts")
    generate(paper_spec, folder, quiet=True)
    return load_artifacts(folder)
