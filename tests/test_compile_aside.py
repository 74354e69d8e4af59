"""generate compiles its C while the checks run (smcgen.build.pipeline._CompileAside).

The emitted C's checks must find the library that compile made (one compile per generation, on the
compile thread), a compiler that fails must be reported where it always was (the emitted checks skipped,
saying why, the artifacts written), and the compile's temporary files must be gone when generate returns.
"""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pytest

from smcgen.build.pipeline import generate

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "tests" / "specs" / "double_integrator.toml"


@pytest.fixture
def fresh_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("SMCGEN_CACHE", str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_one_compile_on_the_compile_thread(tmp_path, fresh_cache, monkeypatch) -> None:
    from smcgen.artifacts import cache

    calls: list[str] = []
    real = cache._build

    def spy(c_file, *args, **kwargs):
        calls.append((c_file.name, threading.current_thread().name))
        return real(c_file, *args, **kwargs)

    from smcgen.engines import native

    monkeypatch.setattr(cache, "_build", spy)
    monkeypatch.setattr(native, "_ROLLER", [])  # as in a fresh process (this one may have loaded it)
    out = generate(SPEC, tmp_path / "art", quiet=True, force=True)
    # the artifacts' C compiled once (aside; the emitted checks compile nothing again), the C loop the checks
    # roll its steps with, and the disturbance grids' C the compiled library's checks evaluate w with: nothing
    # compiled in the calling thread
    assert calls[0] == ("double_integrator.c", "smcgen-compile")
    assert {thread for _, thread in calls} == {"smcgen-compile"}
    assert sorted(name for name, _ in calls[1:]) == ["double_integrator_native_grid.c", "smcgen_roll.c"]
    man = json.loads((out / "manifest.json").read_text())
    assert not man["forced"]
    assert [t.name for t in threading.enumerate() if t.name == "smcgen-compile"] == []  # joined
    leftovers = [p for p in fresh_cache.rglob("*") if p.name.startswith(".build-")]
    assert leftovers == []


def test_a_failing_compiler_is_reported_by_the_emitted_checks(tmp_path, fresh_cache, monkeypatch, caplog) -> None:
    """CC=false: the early compile fails; generate still writes the artifacts, the emitted C's check skipped
    with the compiler's failure (as before the compile moved aside)."""
    from smcgen.verify import artifacts as A

    seen: list[list] = []
    real = A.emitted_checks

    def spy(*args, **kwargs):
        out = real(*args, **kwargs)
        seen.append(out)
        return out

    monkeypatch.setattr(A, "emitted_checks", spy)
    monkeypatch.setenv("CC", "false")
    out = generate(SPEC, tmp_path / "art", quiet=True, force=True)
    assert (out / "manifest.json").is_file()
    (checks,) = seen
    assert [c.status for c in checks] == ["skipped"]
    assert "was not compiled" in checks[0].detail and "failed" in checks[0].detail


def test_the_code_checks_roll_with_the_library_compiled_aside(tmp_path, fresh_cache, monkeypatch) -> None:
    """generate's code checks (the design's VM functions) roll their trajectories with the library compiled
    aside (in C), and the emitted checks with the library itself: CasADi's VM rolls none of the base ones."""
    from smcgen.verify import artifacts as A

    used: list[bool] = []
    real = A._rolled

    def spy(*args, **kwargs):
        out = real(*args, **kwargs)
        used.append(out is not None)
        return out

    vm_rolls: list[int] = []
    real_vm = A._trajectory
    monkeypatch.setattr(A, "_rolled", spy)
    monkeypatch.setattr(A, "_trajectory", lambda *a, **k: vm_rolls.append(1) or real_vm(*a, **k))
    generate(SPEC, tmp_path / "art", quiet=True, force=True)
    assert used and all(used) and not vm_rolls  # double_integrator: every trajectory of the base structure
