"""Reading a spec file as TOML (no SymPy here: the runtime uses it to hash specs)."""

from __future__ import annotations

import datetime
import tomllib
from pathlib import Path
from typing import Any

from .errors import SpecError

MAX_SPEC_BYTES = 1_000_000
MAX_NESTING = 32  # a spec needs 4 (scenario.NAME.noise.power[...]); deeper is refused


def _depth(obj: Any) -> int:
    """Nesting depth of lists and tables, without recursion."""
    deepest, stack = 0, [(obj, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if d > MAX_NESTING:
            break
        children = node.values() if isinstance(node, dict) else node if isinstance(node, list) else ()
        stack.extend((c, d + 1) for c in children if isinstance(c, (dict, list)))
    return deepest


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file; a missing file or bad TOML is a :class:`SpecError`."""
    path = Path(path)
    raw = _parse(path, _read_text(path))
    if _depth(raw) > MAX_NESTING:  # same answer whether or not tomllib's recursion gave out first
        raise SpecError(f"{path}: not valid TOML for a spec (arrays or tables nested too deeply)")
    _refuse_datetimes(raw, "")
    return raw


def _read_text(path: Path) -> str:
    """The spec file's text (bounded, UTF-8); what keeps it from being read is a :class:`SpecError`."""
    from ._safeio import InputRefused, read_bytes

    try:
        data = read_bytes(path, MAX_SPEC_BYTES)  # bounded, a regular file only: /dev/zero, a FIFO refused
        text = data.decode("utf-8")
    except InputRefused as exc:
        if "larger than" in str(exc):
            raise SpecError(f"{path}: expected a spec file of at most {MAX_SPEC_BYTES:,} bytes, found more") from None
        if "is a folder" in str(exc):
            raise SpecError(f"{path}: is a folder, expected a spec file") from None
        raise SpecError(f"{path}: cannot read the spec ({exc})") from None
    except FileNotFoundError:
        raise SpecError(f"{path}: no such spec file") from None
    except IsADirectoryError:
        raise SpecError(f"{path}: is a folder, expected a spec file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SpecError(f"{path}: cannot read the spec ({exc})") from None
    return text


def _parse(path: Path, text: str) -> dict[str, Any]:
    """The TOML ``text`` of ``path``; bad TOML (or nesting tomllib's recursion cannot take) is a :class:`SpecError`."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SpecError(f"{path}: not valid TOML ({exc})") from None
    except RecursionError:
        raise SpecError(f"{path}: not valid TOML for a spec (arrays or tables nested too deeply)") from None
    except ValueError as exc:  # tomllib's int() of an integer of more than 4300 digits
        raise SpecError(f"{path}: not valid TOML for a spec ({_digits(exc)})") from None


def _digits(exc: ValueError) -> str:
    return "an integer of more than 4300 digits" if "digits" in str(exc) else str(exc)


def _refuse_datetimes(obj: Any, where: str) -> None:
    """A spec holds no TOML dates or times (they would not even hash): name the first one."""
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        key = f"{where}[{k}]" if isinstance(obj, list) else f"{where}.{k}" if where else str(k)
        if isinstance(v, (datetime.date, datetime.time)):
            raise SpecError(f"{key}: expected a number, string, list or table, found the TOML date/time {v}")
        _refuse_datetimes(v, key)
