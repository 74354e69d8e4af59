"""Shared fixtures.  Compiled libraries go to one cache per test session."""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import io
import os
import pickle
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAPER_SPEC = ROOT / "derivation" / "plasma_torch.toml"
T = TypeVar("T")

# one BLAS thread per process, as the smcgen command runs (smcgen/cli.py); set before the xdist workers start
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
#: the session's compile cache where the environment names none: made here (before the xdist workers start, which
#: inherit it) and removed when the session ends (pytest_unconfigure), so that a run leaves no folder behind
_OWN_CACHE: str | None = None
if "SMCGEN_CACHE" not in os.environ:
    _OWN_CACHE = os.environ["SMCGEN_CACHE"] = tempfile.mkdtemp(prefix="smcgen-test-cache-")
# the generations of the session's spec contents, shared by the tests that make a compile cache of their own
# (a fresh cache to compile into, a fault's): such a test derives a spec only where it is the first to
if "SMCGEN_GENERATIONS" not in os.environ:
    os.environ["SMCGEN_GENERATIONS"] = os.path.join(os.environ["SMCGEN_CACHE"], "generations")

HAS_CC = shutil.which(os.environ.get("CC", "cc")) is not None


def pytest_unconfigure(config: pytest.Config) -> None:
    """The cache this module made, removed by the process that made it (the xdist controller, or the one process)."""
    if _OWN_CACHE is not None and not hasattr(config, "workerinput"):
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


needs_cc = pytest.mark.skipif(not HAS_CC, reason="no C compiler on this machine")


@pytest.fixture(scope="session")
def paper_spec():
    from smcgen.model.spec import load_spec

    return load_spec(PAPER_SPEC)


@pytest.fixture(scope="session")
def paper_design(paper_spec):
    from smcgen.derivation.design import derive

    return derive(paper_spec)


def with_P_scaled(d, factor: float):
    """A copy of design ``d`` whose P (its values and its Lyapunov solution) is ``factor`` times its own."""
    import dataclasses

    import sympy as sp

    wrong = d.lyap.P * factor
    values = dict(d.values)
    for i in range(wrong.shape[0]):
        for j in range(i, wrong.shape[1]):
            values[d.sym["P"][i, j]] = sp.Float(wrong[i, j], 17)
    return dataclasses.replace(d, values=values, lyap=dataclasses.replace(d.lyap, P=wrong))


@pytest.fixture(scope="session")
def paper_artifacts(tmp_path_factory, paper_spec):
    from smcgen.build.pipeline import generate
    from smcgen.runtime.loader import load_artifacts

    def build(folder: Path) -> Path:
        generate(paper_spec, folder / "paper_artifacts", quiet=True)
        return folder / "paper_artifacts"

    # generated (derived, verified, compiled) once per session; each worker loads it
    return load_artifacts(run_once(tmp_path_factory, "paper_artifacts", build))


# ------------------------------------------------------------------ the smcgen command, in this process


def smcgen_cli(*args: object, cwd: Path | str | None = None, env: dict[str, str] | None = None, **_: object):
    """``smcgen ARGS`` run by :func:`smcgen.cli.main` in this process, as ``subprocess.run([python, -m, smcgen, ...],
    capture_output=True, text=True, cwd=cwd, env=os.environ | env)`` would: its exit status, stdout and stderr.

    A fresh interpreter costs its imports (some 4 s for a command that derives: SymPy, CasADi, python-control);
    the tests that prove what only a process shows (an exit code of a real process, a signal, a fresh import)
    keep ``subprocess``.  ``env`` is set for the call and restored; warnings are shown once each, as a fresh
    interpreter shows them.
    """
    from smcgen.cli import main

    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    saved = {k: os.environ.get(k) for k in (env or {})}
    try:
        os.environ.update(env or {})
        if cwd is not None:
            os.chdir(cwd)
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), warnings.catch_warnings():
            warnings.simplefilter("default")
            try:
                code = main(argv)
            except SystemExit as exc:  # argparse's usage errors and --help
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
                if not isinstance(exc.code, int | None):
                    print(exc.code, file=err)
    finally:
        os.chdir(here)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return subprocess.CompletedProcess(["smcgen", *argv], code, out.getvalue(), err.getvalue())


def smcgen_run(argv: Sequence[object], *, cwd=None, check: bool = False, text: bool = False, **_: object):
    """``subprocess.run([sys.executable, "-m", "smcgen", *ARGS], capture_output=True, ...)`` in this process
    (:func:`smcgen_cli`): the same call with ``subprocess.run`` replaced, ``check`` and ``text`` as there."""
    import sys

    head = [str(a) for a in argv[:3]]
    assert head == [sys.executable, "-m", "smcgen"], head
    res = smcgen_cli(*argv[3:], cwd=cwd)
    if not text:
        res = subprocess.CompletedProcess(res.args, res.returncode, res.stdout.encode(), res.stderr.encode())
    if check:
        res.check_returncode()
    return res


# ------------------------------------------------------------------ results shared by the xdist workers
#
# A session fixture runs once per pytest-xdist worker; these helpers make a costly computation run
# once per test session instead: its result is pickled into the session's shared temporary folder
# (the parent of each worker's basetemp, unique to the run) under a file lock, and the other
# worker waits for it and reads it.  Without xdist the folder is the session's own basetemp.


def shared_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    base = tmp_path_factory.getbasetemp()
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "shared"
    root.mkdir(exist_ok=True)
    return root


def _worker_index() -> int:
    name = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
    return int(name[2:]) if name[2:].isdigit() else 0


def run_once(tmp_path_factory: pytest.TempPathFactory, name: str, compute: Callable[[Path], T]) -> T:
    """``compute(folder)`` once per test session (its result must pickle; ``folder`` stays, shared)."""
    return run_split(tmp_path_factory, name, [compute])[0]


def run_split(tmp_path_factory: pytest.TempPathFactory, name: str, parts: Sequence[Callable[[Path], T]]) -> list[T]:
    """Every ``part(folder)`` once per test session, the workers splitting them: each takes the parts
    nobody has taken (worker 0 from the first, worker 1 from the last), then waits for the others'."""
    root = shared_root(tmp_path_factory) / name
    root.mkdir(exist_ok=True)
    order = list(range(len(parts)))
    if _worker_index() % 2:
        order.reverse()
    done: dict[int, T] = {}
    for blocking in (False, True):
        for i in order:
            if i in done:
                continue
            with open(root / f"{i}.lock", "w") as lock:
                try:
                    fcntl.flock(lock, fcntl.LOCK_EX if blocking else fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    continue  # another worker is computing it: come back to it
                record = root / f"{i}.pickle"
                if record.exists():
                    done[i] = pickle.loads(record.read_bytes())
                else:
                    folder = root / f"{i}"
                    if folder.exists():  # a part that raised in another worker: start afresh
                        shutil.rmtree(folder)
                    folder.mkdir()
                    done[i] = parts[i](folder)
                    record.write_bytes(pickle.dumps(done[i]))
    return [done[i] for i in range(len(parts))]


def shared_artifacts(tmp_path_factory: pytest.TempPathFactory, spec: Path, text: str | None = None):
    """The artifacts of ``spec`` (or of ``text`` written to a file of ``spec``'s name), generated once
    per session however many test files and workers ask for the same spec; each caller loads them."""
    from smcgen.build.pipeline import generate
    from smcgen.runtime.loader import load_artifacts

    content = spec.read_text() if text is None else text
    key = hashlib.sha256(f"{spec.name}\0{content}".encode()).hexdigest()[:16]

    def build(folder: Path) -> Path:
        source = spec
        if text is not None:
            source = folder / spec.name
            source.write_text(text)
        return generate(source, folder / "art", quiet=True)

    return load_artifacts(run_once(tmp_path_factory, f"artifacts-{spec.stem}-{key}", build))


# ------------------------------------------------------------------ smcgen verify's checks, once per spec content

_VERIFY_CHECKS: dict[str, list] = {}


@pytest.fixture
def shared_verify(monkeypatch):
    """``smcgen verify SPEC`` (no ``--artifacts``) computes its checks once per spec content in this worker.

    The command still runs whole (parse, derive, render, exit status): only ``verify_all``'s result is shared by
    the tests that ask for this fixture, e.g. the table and the ``--json`` rendering of one spec."""
    from smcgen.build import provenance

    real = provenance.verify_all

    def shared(d, artifacts=None):
        if artifacts is not None:
            return real(d, artifacts)
        if d.spec.hash not in _VERIFY_CHECKS:
            _VERIFY_CHECKS[d.spec.hash] = real(d)
        return _VERIFY_CHECKS[d.spec.hash]

    monkeypatch.setattr(provenance, "verify_all", shared)
