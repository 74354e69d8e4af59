"""A warm interpreter that forks one child per command: ``python -c CODE`` without the 1-2 s a fresh
interpreter pays to import NumPy, SciPy, SymPy, CasADi and python-control (issue 28).

The zygote (:data:`_ZYGOTE`) imports those libraries, nothing of smcgen, and then reads one job a line (JSON)
on stdin: it forks, and the child takes the job's working folder, environment, ``sys.path`` head, argv and
stdout/stderr files, runs the code (``smcgen`` is imported fresh in the child, from wherever its ``sys.path``
finds it) and exits with the code's exit status.  The zygote answers the child's pid, then its exit status.

What the child shares with its zygote, and a fresh interpreter would not: the libraries' import-time state
(a warning one of them printed at import is printed once, by the zygote, not by each command).  The tests that
need a truly fresh interpreter (an import-time warning on stderr, the first import of the libraries) keep
``subprocess``, and so do the bad-input catalogue's real processes (tests/test_spec_validation.py): forked, its
28 ran no faster (4.0 + 6.8 s against 4.2 + 6.9 s for its two halves, three at a time on two cores: a zygote
per thread costs the imports it saves when each thread runs four or five commands).

One zygote per thread, started on first use and stopped at exit; where there is no
``os.fork`` (not POSIX), :func:`run` starts a fresh interpreter instead.
"""

from __future__ import annotations

import atexit
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

_ZYGOTE = r"""
import json, os, sys, traceback
import numpy, scipy.linalg, scipy.signal, sympy, casadi, control
for line in sys.stdin:
    job = json.loads(line)
    sys.stdout.flush()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.chdir(job["cwd"])
            os.environ.update(job["env"])
            if job["path"]:
                sys.path.insert(0, job["path"])
            sys.dont_write_bytecode = True
            for fd, path in ((1, job["stdout"]), (2, job["stderr"])):
                os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), fd)
            sys.stdin = open(os.devnull)
            sys.argv = ["-c", *job["argv"]]
            try:
                exec(compile(job["code"], "<string>", "exec"), {"__name__": "__main__", "__builtins__": __builtins__})
                code = 0
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
                if not isinstance(exc.code, (int, type(None))):
                    print(exc.code, file=sys.stderr)
            except BaseException:
                traceback.print_exc()
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
    print(json.dumps({"pid": pid}), flush=True)
    _, status = os.waitpid(pid, 0)
    print(json.dumps({"exit": os.waitstatus_to_exitcode(status)}), flush=True)
"""

_ZYGOTES = threading.local()


def _zygote() -> subprocess.Popen[str] | None:
    """This thread's zygote, started on first use; None where there is no ``os.fork``."""
    if not hasattr(os, "fork"):
        return None
    proc: subprocess.Popen[str] | None = getattr(_ZYGOTES, "proc", None)
    if proc is None or proc.poll() is not None:
        proc = subprocess.Popen(
            [sys.executable, "-c", _ZYGOTE], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1
        )
        _ZYGOTES.proc = proc
        atexit.register(_stop, proc)
    return proc


def _stop(proc: subprocess.Popen[str]) -> None:
    if proc.poll() is None:
        assert proc.stdin is not None
        proc.stdin.close()
        proc.wait(timeout=10)


def _reply(proc: subprocess.Popen[str], deadline: float) -> dict[str, Any]:
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], max(0.0, deadline - time.monotonic()))
    line = proc.stdout.readline() if ready else ""
    if not line:
        raise TimeoutError("the forked command did not answer in time")
    reply: dict[str, Any] = json.loads(line)
    return reply


def run(
    code: str,
    argv: Sequence[str],
    *,
    cwd: Path,
    out: tuple[Path, Path],
    env: Mapping[str, str] | None = None,
    path: str | None = None,
    timeout: float = 600,
) -> subprocess.CompletedProcess[str]:
    """``python -c CODE ARGV`` forked from a warm interpreter (:data:`_ZYGOTE`): exit status, stdout, stderr.

    ``env``: set in the child (added to the zygote's environment); ``path``: put first on the child's
    ``sys.path`` (and on ``PYTHONPATH`` where a fresh interpreter is started instead); ``out``: the files that
    receive the child's stdout and stderr.
    """
    proc = _zygote()
    if proc is None:
        full = dict(os.environ, **(env or {}))
        if path:
            full["PYTHONPATH"] = path + os.pathsep + full.get("PYTHONPATH", "")
        res = subprocess.run([sys.executable, "-c", code, *argv], env=full, capture_output=True, text=True,
                             timeout=timeout, cwd=str(cwd), check=False)  # fmt: skip
        return res
    job = {"cwd": str(cwd), "env": dict(env or {}), "path": path or "", "argv": list(argv), "code": code,
           "stdout": str(out[0]), "stderr": str(out[1])}  # fmt: skip
    assert proc.stdin is not None
    proc.stdin.write(json.dumps(job) + "\n")
    proc.stdin.flush()
    deadline = time.monotonic() + timeout
    pid = _reply(proc, deadline)["pid"]
    try:
        status = int(_reply(proc, deadline)["exit"])
    except TimeoutError:
        os.kill(pid, signal.SIGKILL)
        proc.kill()
        raise
    return subprocess.CompletedProcess(["python", "-c", code, *argv], status, out[0].read_text(), out[1].read_text())
