"""The generations in the cache (smcgen.artifacts.cache.cached_generation): the same spec content, the same bytes, derived once.

Each test has a compile cache of its own, copied from one in which the paper spec was generated once.
"""

from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import pytest

import smcgen.derivation.design
from conftest import PAPER_SPEC
from smcgen.artifacts.cache import cache_dir
from smcgen.build.pipeline import generate
from smcgen.core.errors import SmcgenWarning


def _tree(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


@pytest.fixture(scope="module")
def generated_once(tmp_path_factory):
    """(a compile cache holding the paper spec's generation, the spec file, the files generated)."""
    root = tmp_path_factory.mktemp("generations")
    spec = root / "paper.toml"
    spec.write_text(PAPER_SPEC.read_text())
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("SMCGEN_CACHE", str(root / "cache"))
        mp.delenv("SMCGEN_GENERATIONS", raising=False)  # kept in this cache
        tree = _tree(generate(spec, root / "first", quiet=True))
    return root / "cache", spec, tree


@pytest.fixture
def own_cache(tmp_path, monkeypatch, generated_once):
    """A copy of the module's compile cache, as the test's $SMCGEN_CACHE."""
    shutil.copytree(generated_once[0], tmp_path / "cache")
    monkeypatch.setenv("SMCGEN_CACHE", str(tmp_path / "cache"))
    monkeypatch.delenv("SMCGEN_GENERATIONS", raising=False)
    return tmp_path


def _refuse_derivation(monkeypatch):
    def refuse(spec):
        raise AssertionError("derived again")

    monkeypatch.setattr(smcgen.derivation.design, "derive", refuse)


def test_the_same_spec_content_elsewhere_is_written_from_the_cache(own_cache, monkeypatch, generated_once):
    _, spec, first = generated_once
    assert len(list((cache_dir() / "generations").iterdir())) == 1
    _refuse_derivation(monkeypatch)
    assert _tree(generate(spec, own_cache / "b", quiet=True)) == first  # byte for byte, manifest included
    with pytest.raises(AssertionError, match="derived again"):  # --force derives: the cache never answers it
        generate(spec, own_cache / "c", force=True, quiet=True)


def test_an_altered_entry_is_never_written(own_cache, monkeypatch, generated_once):
    _, spec, first = generated_once
    (entry,) = (cache_dir() / "generations").iterdir()
    c_file = entry / "plasma_torch.c"
    c_file.write_bytes(c_file.read_bytes().replace(b"casadi_real a0", b"casadi_real b0", 1))
    calls = []
    real = smcgen.derivation.design.derive
    monkeypatch.setattr(smcgen.derivation.design, "derive", lambda s: calls.append(s.name) or real(s))
    assert _tree(generate(spec, own_cache / "b", quiet=True)) == first
    assert calls == ["plasma_torch"]  # derived again, not copied


def test_another_spec_content_is_another_generation_with_its_warnings(own_cache, monkeypatch, generated_once):
    """Another number is another generation; a warning of its derivation is given by every copy of it."""
    _, spec, first = generated_once
    other = own_cache / "other.toml"
    other.write_text(spec.read_text().replace("mu = 150", "mu = 151"))
    real = smcgen.derivation.design.derive

    def warning_derive(s):
        warnings.warn("the derivation says something", SmcgenWarning, stacklevel=2)
        return real(s)

    monkeypatch.setattr(smcgen.derivation.design, "derive", warning_derive)
    with pytest.warns(SmcgenWarning, match="the derivation says something"):
        b = _tree(generate(other, own_cache / "b", quiet=True))
    assert b["manifest.json"] != first["manifest.json"]
    assert len(list((cache_dir() / "generations").iterdir())) == 2
    _refuse_derivation(monkeypatch)
    with pytest.warns(SmcgenWarning, match="the derivation says something"):
        assert _tree(generate(other, own_cache / "c", quiet=True)) == b


def test_a_cached_generation_vouches_for_a_copied_folder(own_cache, monkeypatch, generated_once):
    """An untrusted folder whose bytes are the cached generation of its spec is trusted without deriving;
    ``recheck`` still derives."""
    import smcgen.build.provenance
    from smcgen.artifacts.cache import generations_dir
    from smcgen.build.provenance import provenance

    _, spec, first = generated_once
    folder = own_cache / "copied"
    folder.mkdir()
    for name, data in first.items():
        (folder / name).write_bytes(data)
    for record in (cache_dir() / "trusted").iterdir():
        record.unlink()  # nothing recorded: the folder is untrusted on this machine
    assert generations_dir() == cache_dir() / "generations"

    def refuse(raw, **kw):
        raise AssertionError("regenerated")

    monkeypatch.setattr(smcgen.build.provenance, "regenerate", refuse)
    ok, detail = provenance(folder)
    assert ok and "regenerated from its spec content and found identical" in detail
    with pytest.raises(AssertionError, match="regenerated"):
        provenance(folder, recheck=True)
    (folder / "plasma_torch.c").write_bytes(first["plasma_torch.c"].replace(b"casadi_real a0", b"casadi_real b0", 1))
    for record in (cache_dir() / "trusted").iterdir():
        record.unlink()
    ok, detail = provenance(folder)  # edited (hash recomputed or not): never trusted through the cache
    assert not ok


def test_the_key_follows_the_code_the_compiler_and_the_content(tmp_path, monkeypatch):
    """Any changed line of the package is another digest (the mutation suite's copies never meet this code's
    generations); bytecode does not count; another $CC or spec content is another key."""
    from smcgen.artifacts import cache

    pkg = tmp_path / "pkg"
    shutil.copytree(Path(cache.__file__).resolve().parents[1], pkg, ignore=shutil.ignore_patterns("__pycache__"))
    base = cache._tree_digest(pkg)
    (pkg / "__pycache__").mkdir(exist_ok=True)
    (pkg / "__pycache__" / "x.cpython-311.pyc").write_bytes(b"bytecode")
    assert cache._tree_digest(pkg) == base
    laws = pkg / "laws" / "adaptive.py"
    laws.write_text(laws.read_text().replace("ctx.sym", "ctx.sym ", 1))
    assert cache._tree_digest(pkg) != base
    key = cache._generation_path("a" * 64)
    assert cache._generation_path("b" * 64) != key
    monkeypatch.setenv("CC", "cc -O1")
    assert cache._generation_path("a" * 64) != key
