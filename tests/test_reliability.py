"""Faults in the generated-code cache, concurrency, no compiler, numerical failure, the guard.

Each test damages one thing and shows that the protection catches it: a truncated or
altered library is rebuilt (never loaded), an altered C file or manifest is refused by
``load_artifacts`` with a clear message (``simulate`` regenerating is shown by
tests/test_spec_validation.py::test_fault_is_detected), concurrent
generators end with one valid artifact set (and honour the folder lock), a missing
compiler falls back to CasADi's VM loudly and gives the compiled results, a simulation
that blows up stops with a status and writes what it computed (exit 3), and the
barrier's guard (CONTRACT.md section 3) behaves as specified for both policies,
sample by sample.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import badinputs as bi
from conftest import PAPER_SPEC, ROOT, needs_cc, smcgen_cli
from smcgen.artifacts import cache
from smcgen.artifacts.cache import compiled_library, folder_lock, record_trust
from smcgen.artifacts.manifest import read_manifest
from smcgen.build.provenance import provenance
from smcgen.core._hashing import file_sha256, spec_hash
from smcgen.core._toml import read_toml
from smcgen.core.errors import CodegenError, SmcgenWarning
from smcgen.engines.simulator import simulate
from smcgen.runtime.loader import load_artifacts, stale_reason

COMMITTED = ROOT / "generated" / "plasma_torch"


def _cli(*args, cwd=None, env=None):
    """``smcgen ARGS`` in this process, ``env`` set for the call (the exit status, stdout and stderr a process gives)."""
    return smcgen_cli(*args, cwd=cwd, env=env)


@pytest.fixture(scope="session")
def committed_verified() -> bool:
    """The committed artifacts regenerated once from their spec and found identical (docs/security.md)."""
    ok, detail = provenance(COMMITTED, recheck=True)
    assert ok, detail
    return ok


@pytest.fixture
def artifacts_copy(tmp_path, monkeypatch, committed_verified):
    """A private copy of the committed artifacts and an empty cache, but for the trust record.

    The record is the one :func:`provenance` wrote after regenerating them (the session fixture);
    tests/test_trust.py runs the verification of a fresh cache itself.
    """
    folder = tmp_path / "art"
    shutil.copytree(COMMITTED, folder)
    monkeypatch.setenv("SMCGEN_CACHE", str(tmp_path / "cache"))
    man = read_manifest(folder)
    assert man is not None
    record_trust(man, "regenerated")
    return folder


def _replace(path: Path, data: bytes) -> None:
    """New file content at ``path`` with a new inode: a library this process loaded stays mapped."""
    tmp = path.with_name(path.name + ".new")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _probe(art) -> np.ndarray:
    step = art.step("adaptive")
    p = art.parameter_vector(x0=np.array([0.4, 0.2, 0.2]))
    out = step([0.4, 0.2, 0.2], [0.01, 0.2, 0], p, [0.1, 0.2, 0.3], [0, 0, 0], 1e-3)
    return np.concatenate([np.asarray(v, float).ravel() for v in out])


def _vm_probe(art) -> np.ndarray:
    step = ca.Function.deserialize(art.manifest["functions"][art.law_entry("adaptive")["step"]])
    p = art.parameter_vector(x0=np.array([0.4, 0.2, 0.2]))
    out = step([0.4, 0.2, 0.2], [0.01, 0.2, 0], p, [0.1, 0.2, 0.3], [0, 0, 0], 1e-3)
    return np.concatenate([np.asarray(v, float).ravel() for v in out])


# ------------------------------------------------------------------------ the cache


@needs_cc
@pytest.mark.parametrize("damage", ["truncate", "flip", "empty", "record"])
def test_damaged_library_is_rebuilt_not_loaded(artifacts_copy, damage) -> None:
    first = load_artifacts(artifacts_copy)
    lib, record = first.library, first.build
    good = lib.read_bytes()
    assert file_sha256(lib) == record["sha256"]
    if damage == "truncate":
        _replace(lib, good[: len(good) // 2])
    elif damage == "flip":
        data = bytearray(good)
        data[len(data) // 2] ^= 0xFF
        _replace(lib, bytes(data))
    elif damage == "empty":
        _replace(lib, b"")
    else:  # the record no longer matches the library
        meta = lib.parent / "build.json"
        meta.write_text(meta.read_text().replace(record["sha256"], "0" * 64))
    with pytest.warns(SmcgenWarning, match="does not match the hash recorded in build.json; rebuilding"):
        again = load_artifacts(artifacts_copy)
    assert again.library == lib and file_sha256(lib) == again.build["sha256"]
    assert len(lib.read_bytes()) == len(good)  # a whole library again
    np.testing.assert_allclose(_probe(again), _vm_probe(again), rtol=1e-14, atol=1e-14)


@needs_cc
def test_intact_library_is_not_rebuilt(artifacts_copy) -> None:
    first = load_artifacts(artifacts_copy)
    mtime = first.library.stat().st_mtime_ns
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no warning at all, in particular no "rebuilding"
        again = load_artifacts(artifacts_copy)
    assert again.library.stat().st_mtime_ns == mtime


@needs_cc
def test_cache_key_covers_source_compiler_and_flags(artifacts_copy, monkeypatch) -> None:
    man = json.loads((artifacts_copy / "manifest.json").read_text())
    c_file = artifacts_copy / "plasma_torch.c"
    lib, _ = compiled_library(c_file, man["files"]["plasma_torch.c"])
    monkeypatch.setattr(cache, "COMPILE_FLAGS", (*cache.COMPILE_FLAGS, "-DSMCGEN_TEST_FLAG"))
    lib_flags, record = compiled_library(c_file, man["files"]["plasma_torch.c"])
    assert lib_flags.parent != lib.parent and "-DSMCGEN_TEST_FLAG" in record["flags"]
    monkeypatch.setattr(cache, "compiler_identity", lambda: "cc: another compiler 99")
    lib_cc, record = compiled_library(c_file, man["files"]["plasma_torch.c"])
    assert lib_cc.parent not in (lib.parent, lib_flags.parent) and record["compiler"] == "cc: another compiler 99"


@needs_cc
def test_compiled_library_refuses_a_c_file_that_does_not_match(artifacts_copy) -> None:
    """Never compile altered C into a cache entry keyed by the recorded hash (a poisoned cache)."""
    c_file = artifacts_copy / "plasma_torch.c"
    recorded = file_sha256(c_file)
    c_file.write_text(c_file.read_text() + "\n/* edited */\n")
    with pytest.raises(CodegenError, match="does not match its recorded hash"):
        compiled_library(c_file, recorded)


@pytest.mark.parametrize(
    ("damage", "needle"),
    [
        ("c-flip", "plasma_torch.c is missing or does not match its recorded hash"),
        ("c-delete", "plasma_torch.c is missing or does not match its recorded hash"),
        ("h-edit", "plasma_torch.h is missing or does not match its recorded hash"),
        ("manifest-value", "manifest.json is unreadable or was altered"),
        ("manifest-truncate", "manifest.json is unreadable or was altered"),
        ("manifest-not-json", "manifest.json is unreadable or was altered"),
        ("manifest-delete", "no artifacts in"),
        ("folder-delete", "no artifacts in"),
    ],
)
def test_altered_artifacts_are_refused(artifacts_copy, damage, needle) -> None:
    folder = artifacts_copy
    man = folder / "manifest.json"
    if damage == "c-flip":
        data = bytearray((folder / "plasma_torch.c").read_bytes())
        data[1000] ^= 0x01
        (folder / "plasma_torch.c").write_bytes(bytes(data))
    elif damage == "c-delete":
        (folder / "plasma_torch.c").unlink()
    elif damage == "h-edit":
        (folder / "plasma_torch.h").write_text((folder / "plasma_torch.h").read_text() + "\n")
    elif damage == "manifest-value":  # valid JSON, one value changed, digest not updated
        data = json.loads(man.read_text())
        data["law"] = "fixed"
        man.write_text(json.dumps(data, indent=1, sort_keys=True))
    elif damage == "manifest-truncate":
        man.write_bytes(man.read_bytes()[:5000])
    elif damage == "manifest-not-json":
        man.write_text("[1, 2")
    elif damage == "manifest-delete":
        man.unlink()
    else:
        shutil.rmtree(folder)
    with pytest.raises(CodegenError, match="cannot use the artifacts") as info:
        load_artifacts(folder)
    assert needle in str(info.value) and "run `smcgen generate SPEC`" in str(info.value)
    assert stale_reason(folder, None) is not None


def test_manifest_digest_is_checked_even_if_the_json_is_valid(artifacts_copy) -> None:
    """Changing a recorded file hash inside the manifest (to match an edited C file) is caught."""
    man_path = artifacts_copy / "manifest.json"
    man = json.loads(man_path.read_text())
    c_file = artifacts_copy / "plasma_torch.c"
    c_file.write_text(c_file.read_text() + "\n")
    man["files"]["plasma_torch.c"] = file_sha256(c_file)
    man_path.write_text(json.dumps(man, indent=1, sort_keys=True))
    with pytest.raises(CodegenError, match="unreadable or was altered"):
        load_artifacts(artifacts_copy)


# ------------------------------------------------------------------------ concurrency


def _small_spec(tmp_path: Path) -> Path:
    spec = tmp_path / "small.toml"
    spec.write_text(bi.SMALL)
    return spec


def test_concurrent_generators_end_with_one_valid_artifact_set(tmp_path) -> None:
    spec = _small_spec(tmp_path)
    out = tmp_path / "art"
    env = dict(os.environ, SMCGEN_CACHE=str(tmp_path / "cache"))
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "smcgen", "generate", str(spec), "-o", str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for _ in range(2)
    ]
    results = [(*p.communicate(timeout=300), p.returncode) for p in procs]
    for _, err, code in results:
        assert code == 0, err
    assert stale_reason(out, spec_hash(read_toml(spec))) is None
    # the artifacts, and beside them the record of the spec file they were made from (.source.json, issue 22)
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == [
        "manifest.json",
        "small.c",
        "small.h",
    ]
    assert {p.name for p in out.iterdir() if p.name.startswith(".")} <= {".source.json"}
    from smcgen.build.provenance import open_artifacts

    art = open_artifacts(out, allow_vm=True)  # generated under another cache: verified, then loaded
    assert simulate(art, "nominal").ok


def test_concurrent_simulations_of_an_empty_folder_both_succeed(tmp_path) -> None:
    spec = _small_spec(tmp_path)
    env = dict(os.environ, SMCGEN_CACHE=str(tmp_path / "cache"))
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "smcgen",
                "simulate",
                str(spec),
                "--artifacts",
                str(tmp_path / "art"),
                "-o",
                str(tmp_path / f"out{i}"),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for i in range(2)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    a, b = (np.loadtxt(tmp_path / f"out{i}" / "trajectory.csv", delimiter=",", skiprows=1) for i in range(2))
    np.testing.assert_array_equal(a, b)


def _wait_until_blocked(proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Until ``proc`` waits for a flock (Linux: a "->" line of /proc/locks), or exits."""
    locks = Path("/proc/locks")
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and proc.poll() is None:
        if not locks.exists():
            time.sleep(10.0)  # no way to see the waiter: give it time to reach the lock
            return
        if any(line.split()[1:2] == ["->"] and f" {proc.pid} " in line for line in locks.read_text().splitlines()):
            return
        time.sleep(0.05)


def test_generator_waits_for_the_folder_lock(tmp_path) -> None:
    """A generator does not write into a folder another process holds (the lock is honoured)."""
    spec = _small_spec(tmp_path)
    out = tmp_path / "art"
    out.mkdir()
    env = dict(os.environ, SMCGEN_CACHE=str(tmp_path / "cache"))
    with folder_lock(out):
        proc = subprocess.Popen(
            [sys.executable, "-m", "smcgen", "generate", str(spec), "-o", str(out)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        _wait_until_blocked(proc)
        assert proc.poll() is None, "the generator finished while the lock was held"
        assert sorted(p.name for p in out.iterdir()) == []
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert stale_reason(out, None) is None


def test_reader_waits_for_a_writer(artifacts_copy) -> None:
    """load_artifacts takes the folder's shared lock: it waits while a writer holds it."""
    done = threading.Event()

    def read():
        load_artifacts(artifacts_copy)
        done.set()

    with folder_lock(artifacts_copy):
        t = threading.Thread(target=read)
        t.start()
        time.sleep(0.5)
        assert not done.is_set()
    t.join(timeout=120)
    assert done.is_set()


# ------------------------------------------------------------------------ no compiler


def test_no_compiler_falls_back_to_the_vm_loudly(tmp_path) -> None:
    spec = tmp_path / "pt.toml"
    spec.write_text(PAPER_SPEC.read_text())
    art = tmp_path / "art"
    shutil.copytree(COMMITTED, art)
    vm = _cli(
        "simulate",
        spec,
        "--artifacts",
        art,
        "-o",
        tmp_path / "vm",
        "--scenario",
        "abrupt",
        env={"CC": "/nonexistent/cc", "SMCGEN_CACHE": str(tmp_path / "cache-vm")},
    )
    assert vm.returncode == 0, vm.stderr
    assert "no C compiler found (looked for '/nonexistent/cc'" in vm.stderr
    assert "falling back to CasADi's VM" in vm.stderr and "recorded as backend 'vm'" in vm.stderr
    assert "(vm)" in vm.stdout
    summary = json.loads((tmp_path / "vm" / "summary.json").read_text())
    assert summary["backend"] == "vm" and summary["status"] == "ok"
    assert not list((tmp_path / "cache-vm").glob("*/*.so"))
    if shutil.which(os.environ.get("CC", "cc")) is None:
        return
    cc = _cli(
        "simulate",
        spec,
        "--artifacts",
        art,
        "-o",
        tmp_path / "cc",
        "--scenario",
        "abrupt",
        env={"SMCGEN_CACHE": str(tmp_path / "cache-cc")},
    )
    assert cc.returncode == 0, cc.stderr
    assert json.loads((tmp_path / "cc" / "summary.json").read_text())["backend"] == "compiled"
    a = np.loadtxt(tmp_path / "vm" / "trajectory.csv", delimiter=",", skiprows=1)
    b = np.loadtxt(tmp_path / "cc" / "trajectory.csv", delimiter=",", skiprows=1)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)


def test_vm_fallback_can_be_refused(artifacts_copy, monkeypatch) -> None:
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.raises(CodegenError, match="no C compiler found"):
        load_artifacts(artifacts_copy, allow_vm=False)
    art = load_artifacts(artifacts_copy)
    assert art.backend == "vm" and art.library is None


# ------------------------------------------------------------------------ numerical failure


@needs_cc
def test_blow_up_exits_3_and_writes_what_was_computed(tmp_path) -> None:
    spec = tmp_path / "pt.toml"
    spec.write_text(PAPER_SPEC.read_text().replace("dt = 0.001", "dt = 0.4", 1))
    out = tmp_path / "out"
    res = _cli(  # a real process's exit 3: tests/test_robustness.py::test_no_numpy_warning_before_an_exit_3_message
        "simulate", spec, "--artifacts", tmp_path / "art", "-o", out, env={"SMCGEN_CACHE": str(tmp_path / "cache")}
    )
    assert res.returncode == 3, res.stderr
    assert "Traceback" not in res.stderr
    assert "smcgen: error: the simulation failed: state z is beyond the state bound 1e+08 at sample" in res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"].startswith("failed: state z is beyond the state bound")
    k = summary["failed_at"]
    assert f"at sample {k + 1}" in summary["status"]
    rows = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1, ndmin=2)
    assert rows.shape[0] == k + 1 == summary["steps"] and np.isfinite(rows).all()
    assert abs(rows[-1, 3]) < 1e8  # the rows written are the ones computed before the bound was crossed


@needs_cc
def test_state_bound_option_and_partial_results(tmp_path, paper_artifacts) -> None:
    full = simulate(paper_artifacts, "nominal", "adaptive")
    cut = simulate(paper_artifacts, "nominal", "adaptive", state_bound=0.41)
    assert not cut.ok and cut.status.startswith("failed: state z is beyond the state bound 0.41 at sample")
    k = cut.failed_at
    assert len(cut.t) == k + 1 and np.abs(cut.x).max() <= 0.41 and abs(cut.x_final[2]) > 0.41
    np.testing.assert_array_equal(cut.x, full.x[: k + 1])  # exactly what the full run computed
    np.testing.assert_array_equal(cut.u, full.u[: k + 1])
    res = _cli(
        "simulate", PAPER_SPEC, "--artifacts", paper_artifacts.folder, "-o", tmp_path / "o", "--state-bound", "0.41"
    )
    assert res.returncode == 3, res.stderr
    assert json.loads((tmp_path / "o" / "summary.json").read_text())["status"] == cut.status
    bad = _cli(
        "simulate", PAPER_SPEC, "--artifacts", paper_artifacts.folder, "-o", tmp_path / "p", "--state-bound", "-1"
    )
    assert bad.returncode == 2 and "--state-bound" in bad.stderr and not (tmp_path / "p").exists()


@needs_cc
def test_nan_is_caught_at_its_sample(tmp_path) -> None:
    spec = tmp_path / "pt.toml"
    text = PAPER_SPEC.read_text()
    old = 'disturbance = ["0.2*sin(1.5*pi*t)"]\n\n[scenario.noise]'
    assert old in text
    spec.write_text(text.replace(old, 'disturbance = ["ifelse(t < 0.25, 0.2, sqrt(t - 1))"]\n\n[scenario.noise]'))
    out = tmp_path / "out"
    res = _cli(
        "simulate", spec, "--artifacts", tmp_path / "art", "-o", out, env={"SMCGEN_CACHE": str(tmp_path / "cache")}
    )
    assert res.returncode == 3, res.stderr
    summary = json.loads((out / "summary.json").read_text())
    # w is NaN from t = 0.25: only the last RK4 stage of sample 249 sees it, and w enters z' only,
    # so x_250 has a NaN z (and finite x, y)
    assert summary["status"] == "failed: state z is not finite at sample 250 (t = 0.25)"
    rows = np.loadtxt(out / "trajectory.csv", delimiter=",", skiprows=1)
    assert rows.shape[0] == 250 and np.isfinite(rows).all()
    fx, fy, fz = summary["final_state"]
    assert fx is not None and fy is not None and fz is None


# ------------------------------------------------------------------------ the guard, both policies


def _check_section_3(res, *, v0: float, Gamma: float, eps: float, sf: float, saturate: bool, v_max: float) -> None:
    """Steps 2 and 5 of CONTRACT.md section 3, sample by sample, from the logged sigma alone.

    v_a is not logged: it is rebuilt here from va0 and the logged |sigma| and mode.
    """
    ns = np.abs(res.sigma[:, 0])
    mode, vhat, guard, dt = res.mode, res.vhat, res.guard, res.dt
    near = lambda a, b: abs(a - b) <= 1e-12 * max(1.0, abs(b))  # noqa: E731
    va = v0
    for k in range(len(ns) - 1):
        if mode[k] == 0:
            assert near(vhat[k], va) and guard[k] == 0, k
            fires = sf > 0 and ns[k] <= sf * eps
            assert mode[k + 1] == (1 if fires else 0), k
            va_next = va + dt * Gamma * ns[k]
        else:
            assert mode[k] == 1
            if ns[k] < eps:
                assert guard[k] == 0 and near(vhat[k], ns[k] / (eps - ns[k])), k
                assert mode[k + 1] == 1, k
            else:
                assert guard[k] == 1, k
                assert near(vhat[k], v_max if saturate else va), k
                assert mode[k + 1] == (1 if saturate else 0), k
            va_next = va
        va = va_next


@needs_cc
@pytest.mark.parametrize(
    ("policy", "scenario"), [("readapt", "nominal"), ("readapt", "abrupt"), ("saturate", "abrupt")]
)
def test_barrier_guard_follows_section_3(paper_artifacts, policy, scenario) -> None:
    """epsilon = 0.1 < mu dt = 0.15: the sampled quasi-sliding band does not fit in the barrier,
    so |sigma| >= epsilon happens in the barrier phase and the guard engages."""
    saturate = policy == "saturate"
    over = {"epsilon": 0.1, "guard": policy, "v_max": 1500.0}
    res = simulate(paper_artifacts, scenario, "adaptive", overrides=over)
    assert res.ok
    s = res.summary()
    assert s["guard_events"] > 0
    _check_section_3(res, v0=0.2, Gamma=0.3, eps=0.1, sf=0.5, saturate=saturate, v_max=1500.0)
    g = res.guard > 0.5
    after = np.flatnonzero(g[:-1])
    if saturate:  # mode stays 1 from the switch on; vhat = v_max on every guard sample
        assert res.mode[np.flatnonzero(res.mode)[0] :].min() == 1
        assert np.all(res.vhat[g] == 1500.0)
        assert s["guard_episodes"] < s["guard_events"]
    else:  # each guard sample re-enters the adaptive phase: mode_{k+1} = 0
        assert np.all(res.mode[after + 1] == 0)
        assert s["guard_episodes"] == s["guard_events"]


@needs_cc
def test_no_guard_with_the_paper_epsilon(paper_artifacts) -> None:
    """epsilon = 0.3 > mu dt: the guard never engages in the paper's scenarios (both policies)."""
    for scenario in ("nominal", "abrupt"):
        for sat in (0, 1):
            guard = "saturate" if sat else "readapt"
            res = simulate(paper_artifacts, scenario, "adaptive", overrides={"guard": guard, "v_max": 1500.0})
            assert res.ok and res.summary()["guard_events"] == 0
            _check_section_3(res, v0=0.2, Gamma=0.3, eps=0.3, sf=0.5, saturate=bool(sat), v_max=1500.0)


# ------------------------------------------------------------------------ usage errors


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["-o", "afile"], "-o: expected a folder"),
        (["--state-bound", "-1"], "--state-bound"),
        (["--state-bound", "inf"], "--state-bound"),
        (["--repeat", "0"], "--repeat"),
        (["--scenario", "nope"], "--scenario: no scenario named 'nope'"),
    ],
)
def test_usage_errors_write_nothing(tmp_path, args, needle) -> None:
    (tmp_path / "spec.toml").write_text(bi.BASE)
    (tmp_path / "afile").write_text("")
    before = sorted(p.name for p in tmp_path.iterdir())
    out = bi.run_cli(["simulate", "spec.toml", *args], tmp_path)
    assert out.exit == 2 and needle in out.stderr[-1] and out.stderr[-1].startswith("smcgen: error: "), out.stderr
    if "--scenario" not in args:  # refused before anything is generated (a scenario name needs the artifacts)
        assert len(out.stderr) == 1 and sorted(p.name for p in tmp_path.iterdir()) == before
    assert not (tmp_path / "results").exists()
