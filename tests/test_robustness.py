"""Resources, exit codes and output (issue 11, classes 3 and 4): sweeps bounded in memory and
processes, simulations refused above a memory limit, write failures checked before the work
(exit 4 naming the path), sweep inputs checked (exit 2), a sweep with no run ok (exit 3),
another plant's artifact folder kept, the compiler command split and timed out."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import badinputs as bi
from conftest import PAPER_SPEC, needs_cc
from smcgen.core.errors import SmcgenIOError

pytestmark = needs_cc

SHORT = PAPER_SPEC.read_text().replace("t_final = 20.0", "t_final = 0.5")


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """A folder with spec.toml (the paper's, 0.5 s) and its artifacts in art/."""
    from smcgen.build.pipeline import generate

    folder = tmp_path_factory.mktemp("robust")
    (folder / "spec.toml").write_text(SHORT)
    generate(folder / "spec.toml", folder / "art", quiet=True)
    return folder


def _cli(args, cwd, env=None, **kw):
    return subprocess.run(
        [sys.executable, "-m", "smcgen", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, **(env or {})},
        check=False,
        **kw,
    )


def _children(pid: int) -> list[int]:
    out = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if ppid == pid:
                out.append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _start_sweep(short, out):
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "smcgen", "sweep", "spec.toml", "--artifacts", "art", "--samples", "100000000"),
            *("--workers", "2", "--no-progress", "-o", str(out)),
        ],
        cwd=short,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 60
    workers: list[int] = []
    while time.time() < deadline and len(workers) < 2:
        time.sleep(0.2)
        workers = _children(proc.pid)
    assert len(workers) == 2, "the sweep did not start its workers"
    time.sleep(1.0)
    return proc, workers


# ------------------------------------------------------------------ 1. sweeps bounded


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_killed_sweep_leaves_no_worker(short, tmp_path):
    """SIGKILL of the sweep: its workers die too (PR_SET_PDEATHSIG / watchdog), within a short wait."""
    proc, workers = _start_sweep(short, tmp_path / "out")
    proc.kill()
    proc.wait()
    deadline = time.time() + 5
    while time.time() < deadline and any(_alive(w) for w in workers):
        time.sleep(0.1)
    assert not [w for w in workers if _alive(w)]


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_terminated_sweep_stops_its_workers_and_keeps_its_rows(short, tmp_path):
    out = tmp_path / "out"
    proc, workers = _start_sweep(short, out)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 143, err
    assert "terminated (SIGTERM)" in err and "Traceback" not in err
    assert not [w for w in workers if _alive(w)]
    partial = out / "runs.partial.csv"
    assert partial.is_file() and not (out / "runs.csv").exists()
    lines = partial.read_text().splitlines()
    assert lines[0].startswith("run,") and len(lines) > 1
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporary left


def test_workers_are_capped_at_the_cores(short):
    from smcgen.apps.sweep import max_workers, sweep

    with pytest.warns(UserWarning, match=rf"--workers 100000: more than the {max_workers()} usable cores"):
        rows = sweep(short / "art", [{}, {}], workers=100000, progress=False, metrics=["status"])
    assert [r["status"] for r in rows] == ["ok", "ok"]


def test_monte_carlo_runs_are_drawn_lazily(short):
    from smcgen.apps.sweep import iter_monte_carlo_runs, monte_carlo_runs
    from smcgen.runtime.loader import load_artifacts

    art = load_artifacts(short / "art")
    t0 = time.perf_counter()
    it = iter_monte_carlo_runs(art, 10**12, seed=4, x0_spread=0.1, amplitude=(0.5, 2.0))
    first = [next(it) for _ in range(3)]
    assert time.perf_counter() - t0 < 5
    assert first == monte_carlo_runs(art, 3, seed=4, x0_spread=0.1, amplitude=(0.5, 2.0))


def test_sweep_rows_stream_in_order_with_a_bounded_window(short):
    """iter_sweep draws runs only a few batches ahead of the rows it has yielded."""
    from smcgen.apps.sweep import iter_sweep

    drawn = 0

    def runs():
        nonlocal drawn
        for i in range(10**9):
            drawn += 1
            yield {"overrides": {"mu": 100.0 + i % 50}}

    gen = iter_sweep(short / "art", runs(), workers=2, batch_size=2, progress=False, metrics=["status"])
    rows = [next(gen) for _ in range(10)]
    gen.close()
    assert [r["run"] for r in rows] == list(range(10))
    assert drawn <= 10 + 2 * 4 * 2 + 2  # the rows yielded plus the window (4 batches per worker)


def test_sweep_writer_streams_to_a_temporary_then_replaces(tmp_path):
    from smcgen.apps.sweep import SweepWriter

    w = SweepWriter(tmp_path, ["x0_a", "status", "iae"], ["a"])
    w.add({"x0": [1.0]}, {"run": 0, "status": "ok", "iae": 2.0})
    assert not (tmp_path / "runs.csv").exists() and len(list(tmp_path.glob(".runs.csv.*.tmp"))) == 1
    w.add({"x0": [2.0]}, {"run": 1, "status": "failed: x", "iae": None})
    w.close({"law": "adaptive"})
    assert (tmp_path / "runs.csv").read_text().splitlines() == [
        "run,x0_a,status,iae",
        "0,1.0,ok,2.0",
        "1,2.0,failed: x,",
    ]
    summary = json.loads((tmp_path / "sweep.json").read_text())
    assert summary["ok"] == 1 and summary["failed"] == 1 and summary["metrics"]["iae"]["median"] == 2.0
    assert not list(tmp_path.glob(".*"))
    w2 = SweepWriter(tmp_path / "b", ["status"], ["a"])
    w2.add({}, {"run": 0, "status": "ok"})
    assert w2.abort() == tmp_path / "b" / "runs.partial.csv" and not list((tmp_path / "b").glob(".*"))


def test_sweep_median_sample_is_bounded(tmp_path, monkeypatch):
    import smcgen.apps.sweep as sw

    monkeypatch.setattr(sw, "MEDIAN_SAMPLE", 100)
    w = sw.SweepWriter(tmp_path, ["status", "iae"], ["a"])
    for i in range(1001):
        w.add({}, {"run": i, "status": "ok", "iae": float(i)})
    assert len(w.values["iae"]) == 100
    agg = w.summary()["metrics"]["iae"]
    assert agg["min"] == 0 and agg["max"] == 1000 and agg["count"] == 1001 and agg["median_of_sample"] == 100
    assert 250 < agg["median"] < 750


# ------------------------------------------------------------------ 2. memory


def test_simulation_above_the_memory_limit_is_refused_before_it_runs(short, monkeypatch):
    monkeypatch.setenv("SMCGEN_MAX_MEMORY", "100K")
    out = bi.run_cli(["simulate", "spec.toml", "--artifacts", "art", "-o", "mem"], short)
    assert out.exit == 4, out.stderr
    msg = out.stderr[-1]
    assert msg.startswith("smcgen: error: the run needs about ") and "500 samples" in msg
    assert "$SMCGEN_MAX_MEMORY" in msg and "scenario.t_final" in msg and "scenario.dt" in msg
    assert not (short / "mem").exists()


def test_memory_limit_default_and_bad_value(monkeypatch):
    from smcgen.engines.simulator import memory_limit

    monkeypatch.delenv("SMCGEN_MAX_MEMORY", raising=False)
    limit, why = memory_limit()
    assert limit is None or (limit > 0 and "half the available memory" in why)
    monkeypatch.setenv("SMCGEN_MAX_MEMORY", "2G")
    assert memory_limit()[0] == 2 << 30
    monkeypatch.setenv("SMCGEN_MAX_MEMORY", "lots")
    from smcgen.core.errors import SmcgenIOError

    with pytest.raises(SmcgenIOError, match="SMCGEN_MAX_MEMORY"):  # the environment, not the spec: exit 4
        memory_limit()


def test_trajectory_is_written_in_chunks(short, tmp_path, monkeypatch):
    import smcgen.engines.simulator as sim
    from smcgen.runtime.loader import load_artifacts

    res = sim.simulate(load_artifacts(short / "art"))
    sim.write_results(res, tmp_path / "a")
    monkeypatch.setattr(sim, "WRITE_CHUNK", 7)
    sim.write_results(res, tmp_path / "b")
    assert (tmp_path / "a" / "trajectory.csv").read_text() == (tmp_path / "b" / "trajectory.csv").read_text()
    assert len((tmp_path / "b" / "trajectory.csv").read_text().splitlines()) == 501


# ------------------------------------------------------------------ 3. write failures


@pytest.mark.parametrize(
    "argv",
    [
        ["simulate", "spec.toml", "--artifacts", "art"],
        ["sweep", "spec.toml", "--artifacts", "art", "--samples", "2", "--workers", "1", "--no-progress"],
        ["export", "spec.toml", "--artifacts", "art"],
        ["generate", "spec.toml"],
        ["plot", "art"],
        ["paper"],
        ["tune", "spec.toml", "--vary", "mu", "--artifacts", "art"],
    ],
)
@pytest.mark.parametrize(
    ("out", "code", "needle"), [("afile/sub", 4, "afile is a file"), ("afile", 2, "found the file")]
)
def test_unwritable_output_is_refused_before_any_work(short, argv, out, code, needle):
    (short / "afile").write_text("")
    before = sorted(p.name for p in short.iterdir())
    res = bi.run_cli([*argv, "-o", out], short)
    assert res.exit == code, res.stderr
    assert needle in res.stderr[-1] and res.stderr[-1].startswith("smcgen: error: ")
    assert sorted(p.name for p in short.iterdir()) == before


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="needs /proc")
def test_read_only_location_is_exit_4(short):
    res = bi.run_cli(["simulate", "spec.toml", "--artifacts", "art", "-o", "/proc/smcgen-out"], short)
    assert res.exit == 4 and "/proc/smcgen-out" in res.stderr[-1], res.stderr


def test_cache_folder_that_is_a_file_is_exit_4(short, tmp_path, monkeypatch):
    (tmp_path / "cachefile").write_text("")
    monkeypatch.setenv("SMCGEN_CACHE", str(tmp_path / "cachefile"))
    res = bi.run_cli(["simulate", "spec.toml", "--artifacts", "art", "-o", "o"], short)
    assert res.exit == 4 and "cachefile is a file" in res.stderr[-1], res.stderr
    assert not (short / "o").exists()


def test_disk_full_is_exit_4_and_leaves_no_half_file(short, tmp_path, monkeypatch):
    import smcgen.core._hashing as h

    real = os.fdopen

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(h.os, "fdopen", lambda fd, mode="r", *a, **k: Full(real(fd, mode, *a, **k)))
    with pytest.raises(SmcgenIOError, match=r"cannot write .*x\.json: No space left on device"):
        h.atomic_write(tmp_path / "x.json", "{}")
    assert list(tmp_path.iterdir()) == []
    res = bi.run_cli(["simulate", "spec.toml", "--artifacts", "art", "-o", "full"], short)
    assert res.exit == 4 and "No space left on device" in res.stderr[-1] and "trajectory.csv" in res.stderr[-1]
    assert not [p for p in (short / "full").iterdir()] if (short / "full").exists() else True


def test_os_error_is_exit_4_not_a_bug(short, monkeypatch):
    from smcgen import cli

    def boom(a):
        raise PermissionError(errno.EACCES, "Permission denied", "/some/where")

    monkeypatch.setattr(cli, "_cmd_verify", boom)
    res = bi.run_cli(["verify", "spec.toml"], short)
    assert res.exit == 4 and res.stderr == ["smcgen: error: I/O error /some/where: Permission denied"]


# ------------------------------------------------------------------ 4. sweep inputs


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--samples", "2", "--seed", "-1"], "--seed: expected a non-negative integer"),
        (["--samples", "2", "--x0-spread", "inf"], "--x0-spread: expected a finite number >= 0"),
        (["--samples", "2", "--x0-spread", "nan"], "--x0-spread: expected a finite number >= 0"),
        (["--samples", "2", "--x0-spread", "-0.1"], "--x0-spread: expected a finite number >= 0"),
        (["--runs", "r_amp.json"], "run 0: disturbance_amplitude: expected a number or a list of numbers"),
        (["--runs", "r_x0.json"], "run 1: x0: expected a list of numbers"),
        (["--runs", "r_seed.json"], "run 0: noise_seed: expected a non-negative integer"),
        (["--runs", "r_deep.json"], "nested too deeply"),
    ],
)
def test_sweep_inputs_are_checked(short, args, needle):
    (short / "r_amp.json").write_text('[{"disturbance_amplitude": "x"}]')
    (short / "r_x0.json").write_text('[{}, {"x0": "abc"}]')
    (short / "r_seed.json").write_text('[{"noise_seed": 1.5, "scenario": "noise"}]')
    (short / "r_deep.json").write_text("[" * 100000 + "]" * 100000)
    res = bi.run_cli(["sweep", "spec.toml", "--artifacts", "art", *args, "--workers", "1", "-o", "sw"], short)
    assert res.exit == 2 and needle in res.stderr[-1] and len(res.stderr) == 1, res.stderr
    assert not (short / "sw").exists()


def test_sweep_with_no_run_ok_is_exit_3(short):
    (short / "r_fail.json").write_text('[{"disturbance_amplitude": 1e12}, {"disturbance_amplitude": 1e13}]')
    res = bi.run_cli(
        [
            "sweep",
            "spec.toml",
            "--artifacts",
            "art",
            "--runs",
            "r_fail.json",
            "--workers",
            "1",
            "--no-progress",
            "-o",
            "swf",
        ],
        short,
    )
    assert res.exit == 3, res.stderr
    assert res.stderr[-1].startswith("smcgen: error: no run of the sweep ended ok (2 failed, 0 refused)")
    assert json.loads((short / "swf" / "sweep.json").read_text())["failed"] == 2
    (short / "r_ref.json").write_text('[{"overrides": {"mu": -1}}]')
    res = bi.run_cli(
        [
            "sweep",
            "spec.toml",
            "--artifacts",
            "art",
            "--runs",
            "r_ref.json",
            "--workers",
            "1",
            "--no-progress",
            "-o",
            "swr",
        ],
        short,
    )
    assert res.exit == 2 and "every run was refused" in res.stderr[-1], res.stderr


# ------------------------------------------------------------------ 5. output and environment


def test_generate_refuses_another_plants_artifact_folder(short, tmp_path):
    other = tmp_path / "other.toml"
    other.write_text(SHORT.replace('name = "plasma_torch"', 'name = "other_plant"', 1))
    before = {p.name: p.read_bytes() for p in (short / "art").iterdir() if p.is_file()}
    res = bi.run_cli(["generate", str(other), "-o", "art"], short)
    assert res.exit == 2, res.stderr
    assert "holds the artifacts of 'plasma_torch', not of 'other_plant'" in res.stderr[-1]
    assert {p.name: p.read_bytes() for p in (short / "art").iterdir() if p.is_file()} == before
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "thesis.tex").write_text("x")
    res = bi.run_cli(["generate", str(other), "-o", str(tmp_path / "notes")], short)
    assert res.exit == 2 and "files that are not artifacts" in res.stderr[-1]
    assert bi.run_cli(["generate", "spec.toml", "-o", "art"], short).exit == 0  # its own plant: fine


def test_no_numpy_warning_before_an_exit_3_message(tmp_path):
    text = PAPER_SPEC.read_text()
    old = 'disturbance = ["0.2*sin(1.5*pi*t)"]\n\n[scenario.noise]'
    (tmp_path / "nan.toml").write_text(text.replace(old, 'disturbance = ["sqrt(t - 1)"]\n\n[scenario.noise]'))
    res = _cli(["simulate", "nan.toml", "-o", "out"], tmp_path, env={"PYTHONWARNINGS": "default"})
    assert res.returncode == 3, res.stderr
    assert "RuntimeWarning" not in res.stderr and "encountered" not in res.stderr, res.stderr


def test_compiler_command_with_flags_is_a_compiler(monkeypatch):
    from smcgen.artifacts import cache

    monkeypatch.setenv("CC", f"{os.environ.get('CC', 'cc')} -O2")
    assert cache.compiler_identity() is not None and "-O2 (" in cache.compiler_identity()


def test_compile_timeout_is_exit_4_and_leaves_nothing(short, tmp_path, monkeypatch):
    cc = tmp_path / "hangcc"
    cc.write_text('#!/bin/sh\nif [ "$1" = --version ]; then echo hangcc 1.0; exit 0; fi\nsleep 1000\n')
    cc.chmod(0o755)
    cache_dir = tmp_path / "cache"
    monkeypatch.setenv("SMCGEN_CACHE", str(cache_dir))
    monkeypatch.setenv("CC", str(cc))
    monkeypatch.setenv("SMCGEN_CC_TIMEOUT", "1")
    t0 = time.perf_counter()
    res = bi.run_cli(["simulate", "spec.toml", "--artifacts", str(tmp_path / "a"), "-o", str(tmp_path / "o")], short)
    assert res.exit == 4, res.stderr
    assert time.perf_counter() - t0 < 60
    assert (
        "did not finish in 1 s" in res.stderr[-1]
        and str(cc) in res.stderr[-1]
        and "SMCGEN_CC_TIMEOUT" in res.stderr[-1]
    )
    assert not list(cache_dir.rglob(".build-*"))


def test_stale_build_temporaries_are_swept(tmp_path):
    from smcgen.artifacts.cache import _sweep_stale

    old, new = tmp_path / ".build-1-old.so", tmp_path / ".build-2-new.so"
    old.write_text("")
    new.write_text("")
    os.utime(old, (time.time() - 7200, time.time() - 7200))
    _sweep_stale(tmp_path)
    assert not old.exists() and new.exists()
