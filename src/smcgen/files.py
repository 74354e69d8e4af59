"""File helpers of the public API, for applications built on smcgen (``smcgen.apps``, your own scripts).

* :func:`atomic_write` writes a file through a temporary file and ``os.replace``: a reader
  never sees half a file, an interrupted write leaves the old one.
* :func:`json_safe` turns NumPy scalars and arrays into plain JSON values, NaN and Inf into ``null``.
* :func:`read_toml` reads a spec's TOML (with the nesting limit of docs/spec.md);
  :func:`spec_hash` is its content hash (comments and formatting do not count), as recorded in
  manifests; :func:`file_sha256` a file's SHA-256.
"""

from __future__ import annotations

from ._hashing import atomic_write, file_sha256, json_safe, spec_hash
from ._toml import read_toml

__all__ = ["atomic_write", "file_sha256", "json_safe", "read_toml", "spec_hash"]
