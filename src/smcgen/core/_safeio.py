"""Reading what a user or a folder hands smcgen, bounded (issue 27, causes 1 and 6; docs/security.md).

Every file smcgen reads as *input* (a spec, an artifact folder's manifest and generated files, a
result folder's summary.json and sweep.json, a sweep's runs file) goes through :func:`read_bytes`:

- a symbolic link is not followed where the caller says so (an artifact folder: never out of it);
- only a regular file is read (``/dev/zero``, a FIFO, a socket, a device are refused, not read);
- never more than a stated size is read (checked before reading and again while reading);

and JSON through :func:`parse_json`, which turns a document nested too deeply (``RecursionError``)
or an integer of more than 4300 digits (``ValueError``) into the caller's error with one line.
No SymPy, no NumPy: the lowest layer, used by the runtime and the build layer alike.
"""

from __future__ import annotations

import errno
import json
import os
import stat
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["MAX_ARTIFACT_FILE_BYTES", "MAX_INPUT_BYTES", "InputRefused", "parse_json", "read_bytes", "sha256_bounded"]

#: a generated file or a manifest: the paper plant's are 0.1-0.3 MB, a 15-state chain's a few MB
MAX_ARTIFACT_FILE_BYTES = 256 * 1024 * 1024
#: a result or runs file read back (summary.json, sweep.json, runs.csv/.json)
MAX_INPUT_BYTES = 256 * 1024 * 1024


class InputRefused(ValueError):
    """A file that is not read: a link not followed, not a regular file, larger than its limit (one line)."""


def _check_regular(path: Path, st: os.stat_result, limit: int) -> None:
    if stat.S_ISDIR(st.st_mode):
        raise InputRefused(f"{path} is a folder, expected a file")
    if not stat.S_ISREG(st.st_mode):
        raise InputRefused(f"{path} is not a regular file (a device, FIFO or socket is never read)")
    if st.st_size > limit:
        raise InputRefused(f"{path} is larger than {limit:,} bytes ({st.st_size:,})")


def read_bytes(path: str | os.PathLike[str], limit: int, *, follow_links: bool = True) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them.

    Raises :class:`InputRefused` for a symbolic link (unless ``follow_links``), anything but a
    regular file, a file larger than ``limit``; ``OSError`` (``FileNotFoundError``, ...) as ``open``.
    """
    path = Path(path)
    if not follow_links and path.is_symlink():
        raise InputRefused(f"{path} is a symbolic link (links in an artifact folder are never followed)")
    flags = os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0) | (0 if follow_links else os.O_NOFOLLOW)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        if not follow_links and exc.errno == errno.ELOOP:
            raise InputRefused(f"{path} is a symbolic link (links in an artifact folder are never followed)") from None
        raise
    with open(fd, "rb") as fh:  # (not os.fdopen: one name fewer that a test or a wrapper may replace)
        _check_regular(path, os.fstat(fd), limit)  # the file opened, not a name that may have changed
        data = fh.read(limit + 1)
    if len(data) > limit:
        raise InputRefused(f"{path} is larger than {limit:,} bytes")
    return data


def sha256_bounded(path: str | os.PathLike[str], limit: int = MAX_ARTIFACT_FILE_BYTES) -> str:
    """SHA-256 of a regular file in an artifact folder (links not followed, at most ``limit`` bytes)."""
    import hashlib

    return hashlib.sha256(read_bytes(path, limit, follow_links=False)).hexdigest()


def parse_json(text: str | bytes, what: str, error: Callable[[str], Exception] = InputRefused) -> Any:
    """``json.loads(text)``, or ``error("<what> is not valid JSON (...)")``: one line, never a traceback.

    Covers what ``json`` raises for input: a syntax error, bytes that are not UTF-8, a document
    nested too deeply for the decoder (``RecursionError``), an integer of more than 4300 digits.
    """
    try:
        return json.loads(text)
    except RecursionError:
        raise error(f"{what} is not valid JSON for smcgen (nested too deeply)") from None
    except (ValueError, UnicodeDecodeError) as exc:  # JSONDecodeError is a ValueError; so is the digit limit
        detail = "an integer of more than 4300 digits" if "digits" in str(exc) else str(exc)
        raise error(f"{what} is not valid JSON ({detail})") from None
