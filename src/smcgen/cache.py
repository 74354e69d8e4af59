"""Compiling generated C into a content-addressed cache outside the repository.

The key hashes the C source, the compiler's identity (command, resolved path and
``--version``) and the flags.  A library is compiled into a temporary file and moved into
place with ``os.replace``; its SHA-256 is recorded beside it and checked before
every load, so a truncated or altered library is rebuilt, never loaded.  A
lock on the entry's folder makes concurrent builds of the same key end with one valid library.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import shutil
import subprocess
import tempfile
import warnings
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path
from typing import Any

from ._hashing import atomic_write, file_sha256
from .errors import CodegenError, CompilerNotFound, SmcgenWarning

log = logging.getLogger(__name__)

__all__ = ["COMPILE_FLAGS", "cache_dir", "compiled_library", "compiler_command", "compiler_identity", "folder_lock"]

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
    return f"{cmd} ({os.path.realpath(path)}): {first[0] if first else 'unknown version'}"


def compiler_identity() -> str | None:
    """``'cc (/usr/bin/x86_64-linux-gnu-gcc-12): cc (Debian 12.2.0-14) 12.2.0'``, or ``None``
    if there is no compiler."""
    return _identity(compiler_command())


def _key(c_sha256: str, identity: str) -> str:
    h = hashlib.sha256()
    for part in (c_sha256, identity, " ".join(COMPILE_FLAGS)):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:32]


def _recorded(meta: Path) -> str | None:
    try:
        record = json.loads(meta.read_text())
        return str(record["sha256"]) if isinstance(record, dict) else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


@contextlib.contextmanager
def folder_lock(folder: str | os.PathLike[str], *, shared: bool = False) -> Iterator[None]:
    """An advisory lock on ``folder`` itself (``flock`` on the directory: no lock file is left).

    Writers of an artifact folder hold it exclusively, readers shared, so that two
    processes generating the same plant at once end with one valid artifact set and a
    reader never sees a half-written one; a build of a cache entry holds its folder's
    lock, so concurrent builds of one key end with one valid library.
    """
    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH if shared else fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing releases the lock


def compiled_library(c_file: Path, c_sha256: str, *, verbose: bool = False) -> tuple[Path, dict[str, Any]]:
    """Path of the shared library for ``c_file`` (compiled now if not cached) and its build record.

    A cached library whose SHA-256 differs from the one recorded in its
    ``build.json`` (truncated, altered, or the record edited) is reported on stderr
    and rebuilt; it is never loaded.

    Raises
    ------
    CodegenError
        If there is no C compiler, compilation fails (the message has its output) or
        the cache folder cannot be written.
    """
    identity = compiler_identity()
    if identity is None:
        raise CompilerNotFound(f"no C compiler found (looked for {compiler_command()!r}; set $CC or install gcc)")
    try:
        matches = file_sha256(c_file) == c_sha256
    except OSError:
        matches = False
    if not matches:  # never compile other C into the entry keyed by this hash
        raise CodegenError(f"{c_file} is missing or does not match its recorded hash; run `smcgen generate SPEC`")
    key = _key(c_sha256, identity)
    folder = cache_dir() / key
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CodegenError(f"cannot create the cache folder {folder} ({exc}); set $SMCGEN_CACHE") from None
    lib = folder / (c_file.stem + ".so")
    meta = folder / "build.json"
    with folder_lock(folder):
        recorded = _recorded(meta)
        if lib.is_file() and recorded is not None and file_sha256(lib) == recorded:
            return lib, json.loads(meta.read_text())
        if lib.exists() or meta.exists():
            warnings.warn(
                f"the cached library {lib} does not match the hash recorded in {meta.name}; rebuilding it",
                SmcgenWarning,
                stacklevel=2,
            )
        return lib, _build(c_file, c_sha256, identity, lib, meta, verbose=verbose)


def _build(c_file: Path, c_sha256: str, identity: str, lib: Path, meta: Path, *, verbose: bool) -> dict[str, Any]:
    """Compile into a temporary file, then move the library and its record into place."""
    fd, tmp = tempfile.mkstemp(dir=lib.parent, prefix=".build-", suffix=".so")
    os.close(fd)
    cmd = [shutil.which(compiler_command()) or compiler_command(), *COMPILE_FLAGS, str(c_file), "-o", tmp, "-lm"]
    try:
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, check=False)
        except OSError as exc:
            raise CodegenError(f"cannot run the C compiler: {exc}") from None
        if res.stderr.strip():
            log.warning("%s", res.stderr.rstrip())  # the compiler's warnings stay visible
        if res.returncode != 0:
            output = res.stderr.strip() or res.stdout.strip() or "no output"
            raise CodegenError(
                f"compiling {c_file.name} with {compiler_command()!r} failed (exit {res.returncode}): {output}"
            )
        meta.unlink(missing_ok=True)  # never a new library beside an old record
        os.replace(tmp, lib)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    record = {
        "sha256": file_sha256(lib),
        "compiler": identity,
        "flags": list(COMPILE_FLAGS),
        "source_sha256": c_sha256,
        "command": " ".join([*cmd[:-3], "-o", lib.name, "-lm"]),
    }
    atomic_write(meta, json.dumps(record, indent=1, sort_keys=True))
    if verbose:
        log.info("compiled %s -> %s", c_file.name, lib)
    return record
