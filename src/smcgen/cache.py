"""Compiling generated C into a content-addressed cache outside the repository.

The key hashes the C source, the compiler's identity (command and ``--version``)
and the flags.  A library is compiled into a temporary file and moved into
place with ``os.replace``; its SHA-256 is recorded beside it and checked before
every load, so a truncated or altered library is rebuilt, never loaded.  A
file lock makes concurrent builds of the same key end with one valid library.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
from functools import lru_cache
from pathlib import Path

from ._hashing import atomic_write, file_sha256
from .errors import CodegenError

__all__ = ["COMPILE_FLAGS", "cache_dir", "compiler_command", "compiler_identity", "compiled_library"]

COMPILE_FLAGS = ("-O3", "-fPIC", "-shared")


def cache_dir() -> Path:
    """``$SMCGEN_CACHE``, else ``$XDG_CACHE_HOME/smcgen``, else ``~/.cache/smcgen``."""
    env = os.environ.get("SMCGEN_CACHE")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "smcgen"


def compiler_command() -> str:
    """The C compiler: ``$CC`` or ``cc``."""
    return os.environ.get("CC", "cc")


@lru_cache(maxsize=8)
def _identity(cmd: str) -> str | None:
    path = shutil.which(cmd)
    if path is None:
        return None
    try:
        out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    first = (out.stdout or out.stderr).splitlines()
    return f"{cmd}: {first[0] if first else 'unknown version'}"


def compiler_identity() -> str | None:
    """``'cc: gcc (Debian 12.2.0-14) 12.2.0'``, or ``None`` if there is no compiler."""
    return _identity(compiler_command())


def _key(c_sha256: str, identity: str) -> str:
    h = hashlib.sha256()
    for part in (c_sha256, identity, " ".join(COMPILE_FLAGS)):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:32]


def _valid(lib: Path, meta: Path) -> bool:
    try:
        recorded = json.loads(meta.read_text())["sha256"]
    except (OSError, ValueError, KeyError, TypeError):
        return False
    return lib.is_file() and file_sha256(lib) == recorded


def compiled_library(c_file: Path, c_sha256: str, *, verbose: bool = False) -> tuple[Path, dict]:
    """Path of the shared library for ``c_file`` (compiled now if not cached) and its build record.

    Raises
    ------
    CodegenError
        If there is no C compiler or compilation fails (the message has its output).
    """
    identity = compiler_identity()
    if identity is None:
        raise CodegenError(
            f"no C compiler found (looked for {compiler_command()!r}; set $CC or install gcc)"
        )
    key = _key(c_sha256, identity)
    folder = cache_dir() / key
    folder.mkdir(parents=True, exist_ok=True)
    lib = folder / (c_file.stem + ".so")
    meta = folder / "build.json"
    with open(folder / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if _valid(lib, meta):
            return lib, json.loads(meta.read_text())
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".build-", suffix=".so")
        os.close(fd)
        cmd = [shutil.which(compiler_command()) or compiler_command(), *COMPILE_FLAGS, str(c_file), "-o", tmp, "-lm"]
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        except OSError as exc:
            os.unlink(tmp)
            raise CodegenError(f"cannot run the C compiler: {exc}") from None
        if res.stderr.strip():
            print(res.stderr.rstrip(), file=sys.stderr)  # warnings stay visible
        if res.returncode != 0:
            os.unlink(tmp)
            raise CodegenError(f"compiling {c_file.name} failed (exit {res.returncode}):\n{res.stderr.strip()}")
        os.replace(tmp, lib)
        record = {"sha256": file_sha256(lib), "compiler": identity, "flags": list(COMPILE_FLAGS),
                  "source_sha256": c_sha256, "command": " ".join(cmd[:-3] + ["-o", lib.name, "-lm"])}
        atomic_write(meta, json.dumps(record, indent=1, sort_keys=True))
        if verbose:
            print(f"compiled {c_file.name} -> {lib}", file=sys.stderr)
        return lib, record
