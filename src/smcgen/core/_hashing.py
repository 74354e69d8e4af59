"""Content hashes shared by the derivation and the runtime (no SymPy here)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

#: Bumped whenever the generated code for the same spec would change.
GENERATOR_VERSION = "4"


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _umask()


def canonical_json(obj: Any) -> str:
    """JSON with sorted keys and no insignificant white space."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=True)


def spec_hash(raw: dict[str, Any]) -> str:
    """SHA-256 of the parsed TOML content (comments and layout do not count).

    The order of the scenarios counts (the default scenario is the first where there is no
    ``nominal``); the order of other keys does not.
    """
    scen = raw.get("scenario") if isinstance(raw, dict) else None
    order = list(scen) if isinstance(scen, dict) else []
    return hashlib.sha256(canonical_json({"spec": raw, "scenario_order": order}).encode()).hexdigest()


def file_sha256(path: str | os.PathLike[str]) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def atomic_write(path: str | os.PathLike[str], data: bytes | str) -> None:
    """Write ``data`` to ``path`` through a temporary file and ``os.replace``.

    Raises :class:`~smcgen.core.errors.SmcgenIOError` (an ``OSError``; exit 4) naming ``path`` if
    it cannot be written (read-only, a file in the way, disk full); nothing is left behind.
    """
    path = Path(path)
    if isinstance(data, str):
        data = data.encode()
    with atomic_open(path, "wb") as fh:
        fh.write(data)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], mode: str = "w") -> Iterator[IO[Any]]:
    """A file object writing ``path`` through a temporary file beside it, moved into place with
    ``os.replace`` when the block ends normally; removed if it raises (so a reader never sees
    half a file).  An ``OSError`` becomes :class:`~smcgen.core.errors.SmcgenIOError` naming ``path``."""
    from .errors import SmcgenIOError

    path = Path(path)
    tmp: str | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        with os.fdopen(fd, mode) as fh:
            yield fh
        os.chmod(tmp, 0o666 & ~_UMASK)
        os.replace(tmp, path)
        tmp = None
    except SmcgenIOError:
        raise
    except OSError as exc:
        raise SmcgenIOError(f"cannot write {path}: {exc.strerror or exc}") from exc
    finally:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


def json_safe(obj: Any) -> Any:
    """NumPy scalars to Python numbers, NaN and Inf to null (strict JSON has neither)."""
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item) and getattr(obj, "ndim", None) == 0:
        obj = obj.item()  # a NumPy scalar
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None
