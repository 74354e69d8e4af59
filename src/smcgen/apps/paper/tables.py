"""The tables of ``smcgen paper``: Markdown for the report, CSV for the data (moved here from
:mod:`smcgen.core.metrics`: only the paper writes them, the library's metrics stay a dict per run).

Imports NumPy only.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["METRIC_COLUMNS", "Column", "csv_table", "markdown_table"]


@dataclass(frozen=True)
class Column:
    """One column of a table: the key in a row dict, its heading and its format."""

    key: str
    heading: str
    fmt: str = ".4g"

    def text(self, value: Any) -> str:
        if value is None:
            return "—"
        if isinstance(value, bool):
            return "yes" if value else "no"
        if isinstance(value, (int, np.integer)) and self.fmt == "d":
            return str(int(value))
        if isinstance(value, (float, int, np.floating, np.integer)):
            v = float(value)
            if not math.isfinite(v):
                return str(v)
            return format(v, self.fmt)
        return str(value).replace("|", "\\|")


METRIC_COLUMNS = (
    Column("reach_time", "reach [s]"),
    Column("switch_time", "t̄ [s]"),
    Column("settling_time", "settle x1 [s]"),
    Column("iae", "IAE"),
    Column("ise", "ISE"),
    Column("control_energy", "∫u² dt"),
    Column("peak_abs_u", "peak abs u"),
    Column("control_total_variation", "TV(u)"),
    Column("u_sign_change_fraction", "sign changes of u", ".3f"),
    Column("max_abs_sigma_after_switch", "max abs σ after t̄"),
    Column("max_abs_sigma_after_reach", "max abs σ after reach"),
    Column("residual_x1", "residual abs x1"),
    Column("residual_x2", "residual abs x2"),
    Column("guard_events", "guard samples", "d"),
    Column("guard_episodes", "guard episodes", "d"),
    Column("status", "status", "s"),
)


def markdown_table(rows: Sequence[dict[str, Any]], columns: Sequence[Column]) -> str:
    """A GitHub-flavoured Markdown table of ``rows`` (``None`` shows as —)."""
    head = "| " + " | ".join(c.heading for c in columns) + " |"
    rule = "| " + " | ".join("---" for _ in columns) + " |"
    body = ["| " + " | ".join(c.text(r.get(c.key)) for c in columns) + " |" for r in rows]
    return "\n".join([head, rule, *body]) + "\n"


def csv_table(rows: Sequence[dict[str, Any]], keys: Sequence[str]) -> str:
    """CSV with a header of ``keys``; floats with 17 significant digits, ``None`` empty."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(keys)
    for r in rows:
        out = []
        for k in keys:
            v = r.get(k)
            if v is None:
                out.append("")
            elif isinstance(v, (float, np.floating)):
                out.append(format(float(v), ".17g"))
            else:
                out.append(str(v))
        w.writerow(out)
    return buf.getvalue()
