"""Progress on stderr while a long step works (deriving, checking, compiling: 6-25 s of ``generate`` and
``verify``, and of ``simulate`` where it regenerates).

Off unless switched on: the command line switches it on where stderr is a terminal (``--progress`` also
elsewhere, ``--no-progress`` never); the Python API stays silent unless :func:`configure` is called.  A bar
goes to ``sys.stderr`` only, never to stdout (which ``verify --json`` and scripts parse), and is cleared when
its step ends.  Nested tasks (the checks inside ``generate``) get a line of their own below the outer one.
"""

from __future__ import annotations

import contextlib
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any

__all__ = ["configure", "enabled", "task"]

_STATE: dict[str, Any] = {"enabled": False, "depth": 0}
_LOCK = threading.Lock()


def configure(on: bool) -> None:
    """Show progress bars on stderr (``True``) or not (the default)."""
    _STATE["enabled"] = bool(on)


def enabled() -> bool:
    return bool(_STATE["enabled"])


@contextlib.contextmanager
def task(desc: str, total: int) -> Iterator[Callable[[str], None]]:
    """A bar of ``total`` steps labelled ``desc``; yields ``step(label)``, which shows ``label`` (what runs now)
    and counts the step before it.  Does nothing where progress is off or outside the main thread."""
    if not enabled() or threading.current_thread() is not threading.main_thread():
        yield lambda label: None
        return
    from tqdm import tqdm

    with _LOCK:
        depth = _STATE["depth"]
        _STATE["depth"] = depth + 1
    bar = tqdm(total=total, desc=f"smcgen: {desc}", unit="step", file=sys.stderr, leave=False, position=depth,
               dynamic_ncols=True, bar_format="{desc} {n_fmt}/{total_fmt} [{elapsed}]{postfix}")  # fmt: skip
    started = [False]

    def step(label: str) -> None:
        if started[0]:
            bar.update(1)
        started[0] = True
        bar.set_postfix_str(label, refresh=True)

    try:
        yield step
        if started[0]:
            bar.update(1)
            bar.refresh()
    finally:
        bar.close()
        with _LOCK:
            _STATE["depth"] = depth
