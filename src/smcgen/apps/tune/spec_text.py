"""tuned.toml: the spec's text with the tuned values written in place, checked by re-reading it."""

from __future__ import annotations

import copy
import json
import logging
import math
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

log = logging.getLogger(__package__)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if not math.isfinite(f):
            raise ValueError(f"not a finite number: {f}")
        return repr(f)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise ValueError(f"cannot write {type(v).__name__} as TOML")


def _toml_key(k: str) -> str:
    return k if re.fullmatch(r"[A-Za-z0-9_-]+", k) else json.dumps(k)


_HEADER = re.compile(r"^\s*\[([^\[\]]+)\]\s*(#.*)?$")


_DEPTH = {"[": 1, "{": 1, "]": -1, "}": -1}


def _string_end(text: str, i: int) -> int:
    """The index after the TOML string that starts at ``i`` (basic or literal, single or triple quoted)."""
    c = text[i]
    quote = c * 3 if text.startswith(c * 3, i) else c
    i += len(quote)
    while i < len(text) and not text.startswith(quote, i):
        i += 2 if (c == '"' and text[i] == "\\") else 1
    return i + len(quote)


def _value_end(text: str, start: int) -> int:
    """The end of the TOML value that starts at ``start`` (strings, nested brackets and braces, comments)."""
    depth, i, n = 0, start, len(text)
    while i < n:
        c = text[i]
        if c in "\"'":
            i = _string_end(text, i)
            continue
        if c == "#":
            if depth == 0:
                break
            i = text.find("\n", i)  # a comment inside brackets: to the end of its line
            i = n if i < 0 else i
            continue
        if c == "\n" and depth <= 0:
            break
        depth += _DEPTH.get(c, 0)
        i += 1
    while i > start and text[i - 1] in " \t":
        i -= 1
    return i


@dataclass
class _Place:
    """Where ``key`` is in the text's lines: the table's first and past-the-end lines, the key's line."""

    start_line: int | None  # None: the text has no such table
    end_line: int
    key_line: int | None = None  # None: the table has no such key
    value_col: int = 0  # where the key's value starts in its line


def _find_key(lines: list[str], table: tuple[str, ...], key: str) -> _Place:
    current: tuple[str, ...] = ()
    start_line = 0 if not table else None
    key_re = re.compile(rf"^\s*(\"{re.escape(key)}\"|{re.escape(key)})\s*=\s*")
    for i, line in enumerate(lines):
        h = _HEADER.match(line)
        if h:
            name = tuple(p.strip().strip('"') for p in h.group(1).split("."))
            if current == table and start_line is not None and name != table:
                return _Place(start_line, i)
            current = name
            if name == table:
                start_line = i + 1
            continue
        if current == table and start_line is not None:
            km = key_re.match(line)
            if km:
                return _Place(start_line, len(lines), i, km.end())
    return _Place(start_line, len(lines))


#: the mark of every comment smcgen tune writes into tuned.toml
MARK = "# smcgen tune:"


def _old_value(old: str) -> str:
    """The old value's text for ``was``: as written where it is on one line, else canonical (its comments dropped)."""
    if "\n" not in old:
        return " ".join(old.split())
    try:
        return _toml_value(tomllib.loads(f"v = {old}")["v"])
    except (tomllib.TOMLDecodeError, ValueError):
        return " ".join(old.split())


def _replace_value(text: str, found: int, key: str, value: Any) -> tuple[str, str]:
    """``text`` with the value that starts at ``found`` replaced by ``value``, and the old value's text.

    Issue 22: the comments of the old value described it, so they go.  Comment lines inside a value that
    spans lines go with the value; the comment after it becomes ``# smcgen tune: was OLD`` (in its column
    where it was on the value's line and the new value leaves room, else one space before it; two spaces
    after a value that spanned lines); a value without a comment gets one (but the spec's name).
    """
    end = _value_end(text, found)
    new = _toml_value(value)
    gap = end
    while gap < len(text) and text[gap] in " \t":
        gap += 1
    was = _old_value(text[found:end])
    if gap < len(text) and text[gap] == "#":
        line_end = text.find("\n", gap)
        line_end = len(text) if line_end < 0 else line_end
        line_start = text.rfind("\n", 0, found) + 1
        pad = max(1, (gap - line_start) - (found - line_start) - len(new)) if "\n" not in text[found:end] else 2
        return text[:found] + new + " " * pad + f"{MARK} was {was}" + text[line_end:], was
    if key != "name":
        return text[:found] + new + f"  {MARK} was {was}" + text[end:], was
    return text[:found] + new + text[end:], was


def _note_above(lines: list[str], place: _Place, key: str, was: str) -> list[str]:
    """The lines before the changed key's, with a note under the comment lines right above it (issue 22).

    Those comments (no blank line between) were written for the old value: they are kept, as they may say
    what the number means, with ``# smcgen tune: KEY tuned from OLD; ...`` under them (which replaces such a
    note of an earlier tuning).  The spec's header above its name is not about the name: no note there.
    """
    k = place.key_line
    assert k is not None and place.start_line is not None
    head = lines[:k]
    first = k
    while first > place.start_line and lines[first - 1].lstrip().startswith("#"):
        first -= 1
    if first == k or key == "name":
        return head
    indent = lines[k][: len(lines[k]) - len(lines[k].lstrip())]
    note = f"{indent}{MARK} {key} tuned from {was}; the comment above was written for that value\n"
    if head[-1].lstrip().startswith(MARK):
        return [*head[:-1], note]
    return [*head, note]


def _set_key(text: str, table: tuple[str, ...], key: str, value: Any) -> str:
    """``text`` with ``key = value`` in ``[table]`` (replaced where it is, else added after the table's last key)."""
    lines = text.splitlines(keepends=True)
    offsets = np.cumsum([0] + [len(s) for s in lines]).tolist()
    place = _find_key(lines, table, key)
    if place.key_line is not None:
        # the lines before the key's are as they were (the value is replaced from its line on)
        at = offsets[place.key_line]
        text, was = _replace_value(text, at + place.value_col, key, value)
        return "".join(_note_above(lines, place, key, was)) + text[at:]
    if place.start_line is None:  # no such table: append it
        sep = "" if text.endswith("\n") else "\n"
        return f"{text}{sep}\n[{'.'.join(table)}]\n{_toml_key(key)} = {_toml_value(value)}\n"
    # after the last non-blank, non-comment line of the table
    last = place.start_line - 1
    for j in range(place.start_line, place.end_line):
        s = lines[j].strip()
        if s and not s.startswith("#"):
            last = j
    ins = offsets[last + 1] if last >= 0 else 0
    prefix = "" if ins == 0 or text[ins - 1] == "\n" else "\n"
    return text[:ins] + prefix + f"{_toml_key(key)} = {_toml_value(value)}\n" + text[ins:]


def _header(name: str) -> str:
    """The first line of tuned.toml: a comment smcgen tune did not write is the spec's, about its values."""
    return f"{MARK} the spec {name} with tuned values; unmarked comments are its own, for its values\n"


def _edits(raw: dict[str, Any], expected: dict[str, Any]) -> list[tuple[tuple[str, ...], str, Any]]:
    """The (table, key, value) that turn the spec content ``raw`` into ``expected`` (tables one level deep)."""
    out: list[tuple[tuple[str, ...], str, Any]] = []

    def table(path: tuple[str, ...], old: dict[str, Any], new: dict[str, Any]) -> None:
        for k, v in new.items():
            if isinstance(v, dict) and isinstance(old.get(k), dict) and path == ("controller",):
                table((*path, k), old[k], v)
            elif old.get(k, _MISSING) != v:
                out.append((path, k, v))

    table(("controller",), raw.get("controller", {}), expected["controller"])
    table(("plant",), raw.get("plant", {}), expected["plant"])
    for s, scen in expected["scenario"].items():
        table(("scenario", s), raw["scenario"].get(s, {}), scen)
    return out


_MISSING = object()


def _dump_toml(data: dict[str, Any], head: str) -> str:
    """A whole TOML document of ``data`` (the fallback when the spec's text cannot be edited in place)."""
    lines = [head]
    plain = {k: v for k, v in data.items() if not isinstance(v, dict)}
    lines += [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in plain.items()]

    def tables(prefix: str, d: dict[str, Any]) -> None:
        for k, v in d.items():
            if not isinstance(v, dict):
                continue
            name = f"{prefix}.{_toml_key(k)}" if prefix else _toml_key(k)
            inner = {a: b for a, b in v.items() if not isinstance(b, dict) or a in ("parameters", "noise")}
            if inner or not any(isinstance(b, dict) for b in v.values()):
                lines.append(f"\n[{name}]")
                lines.extend(f"{_toml_key(a)} = {_toml_value(b)}" for a, b in inner.items())
            tables(name, {a: b for a, b in v.items() if isinstance(b, dict) and a not in ("parameters", "noise")})

    tables("", data)
    return "\n".join(lines) + "\n"


def tuned_name(name: str) -> str:
    """The name of a tuned spec: ``<name>_tuned`` (shortened to the name limit where needed)."""
    from smcgen import MAX_NAME

    return name[: MAX_NAME - len("_tuned")].rstrip("_") + "_tuned"


def tuned_spec_text(spec_text: str, overrides: dict[str, Any], scenarios: Sequence[str]) -> str:
    """The spec text with ``overrides`` written in (comments and layout kept), checked by re-reading it.

    ``scenario.<key>`` overrides are written into every scenario of ``scenarios``.
    """
    from smcgen import apply_overrides

    raw = tomllib.loads(spec_text)
    expected = copy.deepcopy(raw)
    for s in scenarios:
        expected = apply_overrides(expected, overrides, s)
    # a spec of its own name (issue 22): its artifacts go to generated/<name>_tuned, never over the spec's
    name = str(raw.get("name", ""))
    expected["name"] = name if name.endswith("_tuned") else tuned_name(name)
    text = spec_text
    try:
        if expected["name"] != name:
            text = _set_key(text, (), "name", expected["name"])
        for table, key, value in _edits(raw, expected):
            text = _set_key(text, table, key, value)
        if not text.startswith(MARK):  # (a tuned.toml tuned again has it already)
            text = _header(name) + text
        if tomllib.loads(text) == expected:
            return text
    except tomllib.TOMLDecodeError:
        pass
    log.warning("tuned.toml: the spec's layout could not be edited in place; written without its comments")
    text = _dump_toml(expected, "# the spec with the values chosen by smcgen tune (its comments could not be kept)")
    if tomllib.loads(text) != expected:
        raise RuntimeError("tune: tuned.toml does not read back as the spec with the tuned values (a bug)")
    return text
