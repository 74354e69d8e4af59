"""File helpers of the public API, for applications built on smcgen (``smcgen.apps``, your own scripts).

* :func:`atomic_write` writes a file through a temporary file and ``os.replace``: a reader
  never sees half a file, an interrupted write leaves the old one; :func:`atomic_open` is the
  same as a file object, for results written in pieces.  Both raise
  :class:`~smcgen.core.errors.SmcgenIOError` (exit 4) naming the path when it cannot be written.
* :func:`check_output_dir` checks, before any work, that a result folder can be written (an
  existing file there is a usage error, exit 2; a folder that cannot be created or written,
  exit 4); :func:`check_cache_dir` the same for the cache folder (``$SMCGEN_CACHE``).
* :func:`json_safe` turns NumPy scalars and arrays into plain JSON values, NaN and Inf into ``null``.
* :func:`read_toml` reads a spec's TOML (with the nesting limit of docs/spec.md);
  :func:`spec_hash` is its content hash (comments and formatting do not count), as recorded in
  manifests; :func:`file_sha256` a file's SHA-256.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from ..core._hashing import _UMASK, atomic_open, atomic_write, file_sha256, json_safe, spec_hash
from ..core._safeio import MAX_INPUT_BYTES, InputRefused, parse_json, read_bytes
from ..core._toml import read_toml
from ..core.errors import SmcgenIOError, SpecError

#: the mode of a file smcgen writes: 0o666 under the process's umask, like open() (a temp file starts 0o600)
NEW_FILE_MODE = 0o666 & ~_UMASK

__all__ = [
    "MAX_INPUT_BYTES",
    "NEW_FILE_MODE",
    "InputRefused",
    "atomic_open",
    "atomic_write",
    "check_cache_dir",
    "check_output_dir",
    "file_sha256",
    "json_safe",
    "parse_json",
    "read_bytes",
    "read_toml",
    "spec_hash",
]


def _probe(folder: Path, what: str, target: Path) -> None:
    """Create and remove a temporary file in ``folder`` (root ignores permission bits, so
    ``os.access`` is not enough; this also finds a read-only file system or a full disk)."""
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=".smcgen-probe-")
    except OSError as exc:
        raise SmcgenIOError(f"{what} {target}: cannot write in {folder}: {exc.strerror or exc}") from None
    os.close(fd)
    os.unlink(tmp)


def check_output_dir(path: str | os.PathLike[str], what: str = "-o") -> Path:
    """Check that the folder ``path`` exists and is writable, or can be created; create nothing.

    Raises
    ------
    SpecError
        ``path`` is an existing file (a usage error, exit 2).
    SmcgenIOError
        ``path`` cannot be created (a file in the way of a parent, a read-only location) or
        written (exit 4); the message names the path.
    """
    target = Path(path)
    if target.exists() and not target.is_dir():
        raise SpecError(f"{what}: expected a folder for the results, found the file {target}")
    folder = target.absolute()
    while not folder.exists():
        if folder.parent == folder:
            break
        folder = folder.parent
    if not folder.is_dir():
        raise SmcgenIOError(f"{what} {target}: cannot create the folder: {folder} is a file, not a folder")
    _probe(folder, what, target)
    return target


def check_cache_dir() -> Path:
    """Check that the cache folder (``$SMCGEN_CACHE``, docs) exists and is writable, or can be created.

    Raises :class:`~smcgen.core.errors.SmcgenIOError` (exit 4) naming the folder otherwise.
    """
    from .cache import cache_dir

    folder = cache_dir()
    what = "the cache folder ($SMCGEN_CACHE)"
    if folder.exists() and not folder.is_dir():
        raise SmcgenIOError(f"{what} {folder} is a file, not a folder; set $SMCGEN_CACHE to a folder")
    probe = folder.absolute()
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir():
        raise SmcgenIOError(f"{what} {folder}: cannot be created, {probe} is a file; set $SMCGEN_CACHE to a folder")
    _probe(probe, what, folder)
    return folder
