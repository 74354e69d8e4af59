"""The gate's last step: the parameter vector ``p`` packed in the manifest's layout (the only place ``p`` is
packed), and the codes of the switching function and the guard."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from ...artifacts.manifest import Manifest
from ...core.errors import SpecError

SWITCHING_CODES = {"sign": 0, "sat": 1, "tanh": 2, "implicit": 3}


GUARD_CODES = {"readapt": 0, "saturate": 1}


_LAYOUTS: dict[str, list[tuple[str, int, int, Any]]] = {}


def _layout(man: Manifest) -> list[tuple[str, int, int, Any]]:
    """(name, offset, size, upper-triangle index or None) of every entry of p: built once per manifest."""
    hit = _LAYOUTS.get(man.digest)
    if hit is None:
        hit = [(e.name, e.offset, e.size, np.triu_indices(e.shape[0]) if e.symmetric else None) for e in man.parameters]
        _LAYOUTS[man.digest] = hit
    return hit


_ENTRIES: dict[str, dict[str, list[tuple[str, int, int, Any]]]] = {}


def _pack_entry(man: Manifest, p: np.ndarray, name: str, value: Any) -> None:
    """Write one parameter's value into its slots of ``p`` (a symmetric matrix: its upper triangle)."""
    by_name = _ENTRIES.get(man.digest)
    if by_name is None:  # the layout's entries by name, once per manifest
        by_name = {}
        for entry in _layout(man):
            by_name.setdefault(entry[0], []).append(entry)
        _ENTRIES[man.digest] = by_name
    for _, offset, size, triu in by_name.get(name, ()):
        arr = np.asarray(value, float)
        p[offset : offset + size] = (arr if triu is None else arr[triu]).ravel()


def _pack(man: Manifest, values: Mapping[str, Any]) -> np.ndarray:
    """The parameter vector in the manifest's layout (a symmetric matrix: its upper triangle)."""
    p = np.empty(man.n_params)
    for name, offset, size, triu in _layout(man):
        v = values.get(name)
        if v is None:
            raise SpecError(f"{name}: no value for this parameter of the artifacts")
        if triu is None and size == 1 and isinstance(v, (int, float)):
            p[offset] = v  # a scalar: no array
            continue
        arr = np.asarray(v, float)
        p[offset : offset + size] = (arr if triu is None else arr[triu]).ravel()
    return p
