"""Figures for any plant, drawn from result folders (``smcgen plot RESULT_DIR [-o DIR]``).

This module reads files only: ``trajectory.csv`` and ``summary.json`` written by
``smcgen simulate`` (CONTRACT.md sections 4, 5.2, 5.3), ``runs.csv`` written by ``smcgen sweep``.
It imports NumPy and matplotlib, never SymPy, python-control or CasADi, so it plots results
copied from any machine.

* :func:`plot_result` -- ``states.png`` (one panel per state, the reference ``ref_<state>`` dashed),
  ``sliding.png`` (s and sigma per channel with the band +-epsilon, and a panel zoomed on the band
  after reach_time), ``gain.png`` (vhat with switch_time marked, mode as a step trace),
  ``inputs.png`` (applied u per input and, where the ``ucmd*`` columns exist, commanded; with a
  panel of the last samples, drawn as the zero-order hold they are).
* :func:`plot_sweep` -- ``sweep_metrics.png`` (a histogram per metric of runs.csv),
  ``sweep_status.png`` (runs by status) and, per varied variable, ``sweep_vs_<variable>.png`` (each
  metric against it, a marker per verdict).
* :func:`plot` -- either, by what the folder holds.

The ``*_figure`` functions return :class:`matplotlib.figure.Figure` objects (for notebooks and
tests); the ``plot_*`` functions write them as PNG (each atomically) and return the paths.

Large files: a trace is drawn through the minimum and the maximum of each bucket of
consecutive samples, one bucket per pixel column of its axes (:func:`envelope_indices`), so
a 10**6-row result draws as fast as a short one and a chattering trace keeps its envelope
(plotting every sample would show the same picture, only slower). Zoom panels are decimated
the same way over their own window. Reading the CSV (``numpy.loadtxt``) is what takes the
time on large files: about 2.5 s of CPU per 10**6 rows of 9 columns, 4 s of 19 (docs/plots.md).

The band epsilon is not in ``summary.json`` of every version: it is taken from, in order,
``summary.json`` ``epsilon`` (``null`` there: no band); its ``overrides.epsilon``; the ``epsilon`` parameter in the
``manifest.json`` of the folder named by ``summary.json`` ``artifacts``; ``[controller]
epsilon`` of the spec named by ``summary.json`` ``spec``. A value found outside ``summary.json``
is used only if it reproduces the recorded reach_time from the sigma columns (so an override or
an edited spec is never drawn as the band); otherwise the band is omitted, and the figure says so.

Matplotlib is used through :class:`~matplotlib.figure.Figure` objects with an Agg canvas, never
through ``pyplot``: plotting here neither changes nor depends on the session's backend. Nothing
is printed: messages go to ``logging.getLogger("smcgen.apps.plot")``.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import time
import tomllib
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from smcgen import SmcgenIOError, SpecError, atomic_write

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = [
    "SWEEP_METRICS",
    "ResultData",
    "SweepData",
    "envelope_indices",
    "gain_figure",
    "inputs_figure",
    "load_result",
    "load_sweep",
    "metrics_figure",
    "plot",
    "plot_result",
    "plot_sweep",
    "result_figures",
    "scatter_figure",
    "sliding_figure",
    "states_figure",
    "status_figure",
    "sweep_figures",
    "unit_of",
    "varied_columns",
]

log = logging.getLogger(__name__)

DPI = 100
WIDTH = 12.0  # inches: 1200 pixels at DPI
TAIL_SAMPLES = 80  # the input zoom: the last samples, drawn as held
BAND_ZOOM = 1.3  # the band zoom shows +-BAND_ZOOM * epsilon
# runs.csv columns drawn by plot_sweep, in this order (those present and not all empty)
SWEEP_METRICS = (
    "iae",
    "ise",
    "control_energy",
    "control_total_variation",
    "peak_abs_u",
    "reach_time",
    "switch_time",
    "max_abs_sigma_after_switch",
    "saturated_fraction",
)
_STATE: dict[str, Any] = {"color": "C0", "lw": 1.0}
_REF: dict[str, Any] = {"color": "k", "lw": 1.0, "ls": "--", "alpha": 0.8}
_S: dict[str, Any] = {"color": "C1", "lw": 0.8, "alpha": 0.9}
_SIGMA: dict[str, Any] = {"color": "C0", "lw": 0.8}
_BAND: dict[str, Any] = {"color": "C3", "lw": 0.9, "ls": "--"}
_APPLIED: dict[str, Any] = {"color": "C0", "lw": 0.8}
_COMMANDED: dict[str, Any] = {"color": "C1", "lw": 0.8, "alpha": 0.6}
_MARK: dict[str, Any] = {"color": "C2", "lw": 1.0, "ls": ":"}

FloatArray = NDArray[np.float64]


# --------------------------------------------------------------------------- reading


@dataclass
class ResultData:
    """A result folder as arrays: columns of ``trajectory.csv`` by role, and ``summary.json``."""

    folder: Path
    t: FloatArray
    states: list[str]
    x: FloatArray  # (N, n)
    ref: FloatArray | None  # (N, n) or None
    u: FloatArray  # (N, m), the applied input
    ucmd: FloatArray | None  # (N, m) or None
    s: FloatArray | None  # (N, m)
    sigma: FloatArray | None  # (N, m)
    vhat: FloatArray | None  # (N,)
    mode: FloatArray | None  # (N,)
    summary: dict[str, Any] = field(default_factory=dict)
    epsilon: float | None = None
    epsilon_source: str = "not found"
    reach_time: float | None = None
    switch_time: float | None = None
    nonfinite: int = 0  # non-finite values in the file (a failed run); drawn as gaps
    est: FloatArray | None = None  # CONTRACT.md 5.10: the observer's estimates (N, n) or None
    est_names: list[str] = field(default_factory=list)

    @property
    def n(self) -> int:
        return len(self.states)

    @property
    def m(self) -> int:
        return int(self.u.shape[1])

    @property
    def label(self) -> str:
        """The folder's last two path components (``plasma_torch/nominal`` under the default OUT)."""
        parts = self.folder.resolve().parts
        return "/".join(parts[-2:]) if len(parts) >= 2 else str(self.folder)

    @property
    def status(self) -> str:
        return str(self.summary.get("status", "unknown"))


@dataclass
class SweepData:
    """``runs.csv`` as columns of strings (empty where a run has no value)."""

    folder: Path
    columns: dict[str, list[str]]
    summary: dict[str, Any] = field(default_factory=dict)

    @property
    def runs(self) -> int:
        return len(next(iter(self.columns.values()), []))

    def numbers(self, name: str, only_ok: bool = True) -> tuple[FloatArray, int]:
        """Finite values of column ``name`` (over the runs with status ok, if there is a status column)
        and how many of those runs have none (empty, NaN or infinite)."""
        col = self.columns.get(name, [])
        status = self.columns.get("status")
        keep = [i for i in range(len(col)) if not only_ok or status is None or status[i] == "ok"]
        vals = np.array([_float(col[i]) for i in keep], float)
        good = vals[np.isfinite(vals)]
        return good, len(keep) - len(good)


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def _read_text(path: Path) -> str:
    from smcgen import MAX_INPUT_BYTES, InputRefused, read_bytes

    try:
        return read_bytes(path, MAX_INPUT_BYTES).decode("utf-8")
    except (InputRefused, UnicodeDecodeError) as exc:
        raise SpecError(f"cannot read {path}: {exc}") from None
    except OSError as exc:
        raise SmcgenIOError(f"cannot read {path}: {exc.strerror or exc}") from None


def _read_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        log.debug("%s: no such file; figures without its times and status", path)
        return {}
    from smcgen import parse_json

    data = parse_json(_read_text(path), f"{path} (expected the summary.json of a result)", SpecError)
    if not isinstance(data, dict):
        raise SpecError(f"{path}: expected a JSON object, found {type(data).__name__}")
    return data


def _numbered(header: Sequence[str], start: int, prefix: str, m: int) -> bool:
    return start >= 1 and list(header[start : start + m]) == [f"{prefix}{i}" for i in range(1, m + 1)]


def _layout(header: list[str], path: Path) -> dict[str, Any]:
    """Column roles from the header of CONTRACT.md section 4 (plus 5.2 ``ref_*`` and 5.3 ``ucmd*``).

    The layout is read by position: ``t``, the n states, optionally their ``ref_<state>``, ``u1..um``,
    optionally ``ucmd1..ucmdm``, ``s1..sm``, ``sigma1..sigmam``, ``vhat``, ``mode``; so a state may be
    called ``u1`` or ``s1`` without confusing it with an input or a sliding variable.
    """
    expected = (
        "expected the header t, <states>, [ref_<state>...], u1..um, [ucmd1..ucmdm], s1..sm, sigma1..sigmam, vhat, mode"
    )
    if not header or header[0] != "t":
        raise SpecError(f"{path}: the header starts with {header[:1]!r}; {expected}")
    roles: dict[str, Any] = {"vhat": None, "mode": None, "s": None, "sigma": None, "ucmd": None, "ref": None}
    end, m_sigma = _trailing_roles(header, roles)
    inputs_at = _input_roles(header, end, m_sigma, roles)
    if inputs_at is None:
        raise SpecError(f"{path}: found no input columns u1..um before the s and sigma columns; {expected}")
    names = header[1:inputs_at]
    k = len(names) // 2
    if len(names) % 2 == 0 and k and names[k:] == [f"ref_{s}" for s in names[:k]]:
        roles["states"] = list(range(1, 1 + k))
        roles["ref"] = list(range(1 + k, inputs_at))
    else:
        roles["states"] = list(range(1, inputs_at))
    if not roles["states"]:
        raise SpecError(f"{path}: no state columns between t and u1; {expected}")
    return roles


def _trailing_roles(header: list[str], roles: dict[str, Any]) -> tuple[int, int]:
    """The roles of the columns after the inputs (est_*, mode, vhat, s and sigma), read from the end into
    ``roles``; the index those columns start at, and the number of sigma columns found (0 without)."""
    end = len(header)
    est = 0  # CONTRACT.md 5.10: the observer's estimates est_<coordinate> after mode
    while end - est > 1 and header[end - est - 1].startswith("est_"):
        est += 1
    if est and end - est > 1 and header[end - est - 1] == "mode":
        roles["est"] = list(range(end - est, end))
        end -= est
    if end > 1 and header[end - 1] == "mode":
        roles["mode"] = end - 1
        end -= 1
    if end > 1 and header[end - 1] == "vhat":
        roles["vhat"] = end - 1
        end -= 1
    m_sigma = next((m for m in range(1, end) if _numbered(header, end - m, "sigma", m)), 0)
    if m_sigma and _numbered(header, end - 2 * m_sigma, "s", m_sigma):
        roles["sigma"] = list(range(end - m_sigma, end))
        roles["s"] = list(range(end - 2 * m_sigma, end - m_sigma))
        end -= 2 * m_sigma
    return end, m_sigma


def _input_roles(header: list[str], end: int, m: int, roles: dict[str, Any]) -> int | None:
    """The inputs before ``end``: u1..um directly followed by ucmd1..ucmdm (5.3), or u1..um at the end (m
    of them where the sigma columns say so), into ``roles``; the index they start at, None without."""
    candidates = [m] if m else list(range(1, end))
    for mm in candidates:
        if _numbered(header, end - 2 * mm, "u", mm) and _numbered(header, end - mm, "ucmd", mm):
            roles["u"] = list(range(end - 2 * mm, end - mm))
            roles["ucmd"] = list(range(end - mm, end))
            return end - 2 * mm
        if _numbered(header, end - mm, "u", mm):
            roles["u"] = list(range(end - mm, end))
            return end - mm
    return None


def _load_table(path: Path) -> tuple[list[str], FloatArray]:
    try:
        with path.open() as fh:
            header = fh.readline().strip().split(",")
            with warnings.catch_warnings():  # a run that failed at sample 0 may have no rows
                warnings.simplefilter("ignore", UserWarning)
                data = np.loadtxt(fh, delimiter=",", ndmin=2, dtype=float)
    except OSError as exc:
        raise SmcgenIOError(f"cannot read {path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise SpecError(f"{path}: not a table of numbers ({exc})") from None
    if data.size == 0:
        data = np.empty((0, len(header)))
    if data.shape[1] != len(header):
        raise SpecError(f"{path}: the header has {len(header)} columns, the rows {data.shape[1]}")
    return header, data


def _sigma_reach(sigma: FloatArray, t: FloatArray, eps: float) -> float | None:
    with np.errstate(invalid="ignore"):
        hit = np.flatnonzero(np.linalg.norm(sigma, axis=1) <= eps)
    return float(t[hit[0]]) if hit.size else None


def _epsilon_candidates(summary: dict[str, Any], folder: Path) -> list[tuple[str, Any, bool]]:
    """(source, value, trusted) in the order of the module docstring."""
    out: list[tuple[str, Any, bool]] = []
    if "epsilon" in summary:
        out.append(("summary.json epsilon", summary["epsilon"], True))
    ov = summary.get("overrides")
    if isinstance(ov, dict) and "epsilon" in ov:
        out.append(("summary.json overrides.epsilon", ov["epsilon"], True))
    art = _existing(summary, folder, "artifacts")
    if art is not None and (art / "manifest.json").is_file():
        out.extend(_manifest_epsilon(art / "manifest.json"))
    spec = _existing(summary, folder, "spec")
    if spec is not None and spec.is_file():
        out.extend(_spec_epsilon(spec))
    return out


def _existing(summary: dict[str, Any], folder: Path, name: str) -> Path | None:
    """The path summary.json records under ``name``, as given or relative to the result's folder, if it exists."""
    value = summary.get(name)
    if not isinstance(value, str) or not value:
        return None
    for p in (Path(value), folder / value):
        if p.exists():
            return p
    return None


def _manifest_epsilon(path: Path) -> list[tuple[str, Any, bool]]:
    """The epsilon parameters of an artifacts' manifest.json (untrusted candidates; none where it is not read)."""
    out: list[tuple[str, Any, bool]] = []
    try:
        manifest = json.loads(path.read_text())
        for par in manifest.get("parameters", []):
            if par.get("name") == "epsilon":
                out.append((f"{path}", par.get("value", [None])[0], False))
    except (OSError, ValueError, AttributeError, TypeError, IndexError) as exc:
        log.debug("%s: not read (%s)", path, exc)
    return out


def _spec_epsilon(spec: Path) -> list[tuple[str, Any, bool]]:
    """The [controller] epsilon of a spec (an untrusted candidate; none where it is not read)."""
    try:
        ctrl = tomllib.loads(spec.read_text()).get("controller", {})
        if isinstance(ctrl, dict) and "epsilon" in ctrl:
            return [(f"{spec} [controller] epsilon", ctrl["epsilon"], False)]
    except (OSError, ValueError) as exc:
        log.debug("%s: not read (%s)", spec, exc)
    return []


def _find_epsilon(data: ResultData) -> None:
    recorded = data.summary.get("reach_time", "absent")
    if "epsilon" in data.summary and data.summary["epsilon"] is None:  # a law run without epsilon (5.1)
        data.epsilon_source = "summary.json epsilon is null"
        log.debug("%s: summary.json epsilon is null; no band", data.folder)
        return
    for source, value, trusted in _epsilon_candidates(data.summary, data.folder):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
            continue
        eps = float(value)
        if not trusted:
            if data.sigma is None:
                continue
            if recorded == "absent":
                log.debug("epsilon %g from %s: not checked (summary.json has no reach_time)", eps, source)
            else:
                mine = _sigma_reach(data.sigma, data.t, eps)
                same = (mine is None and recorded is None) or (
                    mine is not None and isinstance(recorded, (int, float)) and abs(mine - recorded) <= 1e-9
                )
                if not same:
                    log.info(
                        "epsilon %g from %s does not reproduce reach_time %s of summary.json; not used",
                        eps,
                        source,
                        recorded,
                    )
                    continue
        data.epsilon, data.epsilon_source = eps, source
        log.debug("epsilon %g from %s", eps, source)
        return
    log.info("%s: epsilon not found (summary.json, its artifacts, its spec); band not drawn", data.folder)


def load_result(result_dir: str | os.PathLike[str]) -> ResultData:
    """Read ``trajectory.csv`` and ``summary.json`` (if present) of a result folder."""
    folder = Path(result_dir)
    path = folder / "trajectory.csv"
    t0 = time.perf_counter()
    header, table = _load_table(path)
    log.debug("%s: %d rows x %d columns read in %.2f s", path, *table.shape, time.perf_counter() - t0)
    roles = _layout(header, path)
    finite = np.isfinite(table)
    nonfinite = int(table.size - np.count_nonzero(finite))
    if nonfinite:
        table = np.where(finite, table, np.nan)

    def cols(key: str) -> FloatArray | None:
        idx = roles.get(key)
        if idx is None:
            return None
        return table[:, idx]

    x, u = cols("states"), cols("u")
    assert x is not None and u is not None
    data = ResultData(
        folder=folder,
        t=table[:, 0],
        states=[header[i] for i in roles["states"]],
        x=x,
        ref=cols("ref"),
        u=u,
        ucmd=cols("ucmd"),
        s=cols("s"),
        sigma=cols("sigma"),
        vhat=cols("vhat"),
        mode=cols("mode"),
        summary=_read_json(folder / "summary.json"),
        nonfinite=nonfinite,
        est=cols("est"),
        est_names=[header[i] for i in roles.get("est") or []],
    )
    _find_epsilon(data)
    rt = data.summary.get("reach_time")
    if isinstance(rt, (int, float)):
        data.reach_time = float(rt)
    elif "reach_time" not in data.summary and data.epsilon is not None and data.sigma is not None:
        data.reach_time = _sigma_reach(data.sigma, data.t, data.epsilon)
    st = data.summary.get("switch_time")
    if isinstance(st, (int, float)):
        data.switch_time = float(st)
    elif "switch_time" not in data.summary and data.mode is not None and len(data.mode) > 1:
        fired = np.flatnonzero((data.mode[:-1] < 0.5) & (data.mode[1:] > 0.5))  # the rule fires at k: mode_{k+1} = 1
        data.switch_time = float(data.t[fired[0]]) if fired.size else None
    return data


def load_sweep(sweep_dir: str | os.PathLike[str]) -> SweepData:
    """Read ``runs.csv`` and ``sweep.json`` (if present) of a sweep folder."""
    folder = Path(sweep_dir)
    path = folder / "runs.csv"
    reader = csv.reader(io.StringIO(_read_text(path)))
    lineno = 1
    try:
        header = next(reader, None)
        if not header:
            raise SpecError(f"{path}: empty; expected a header line and one row per run")
        columns: dict[str, list[str]] = {name: [] for name in header}
        for lineno, row in enumerate(reader, start=2):
            if len(row) != len(header):
                raise SpecError(f"{path}, line {lineno}: {len(row)} fields, the header has {len(header)}")
            for name, value in zip(header, row, strict=True):
                columns[name].append(value)
    except csv.Error as exc:  # a field over csv's limit (128 KiB), a NUL byte: not a runs.csv smcgen writes
        raise SpecError(f"{path}, line {lineno}: not a runs.csv of smcgen sweep ({exc})") from None
    return SweepData(folder=folder, columns=columns, summary=_read_json(folder / "sweep.json"))


# --------------------------------------------------------------------------- drawing helpers


def envelope_indices(y: NDArray[Any], buckets: int) -> NDArray[np.intp]:
    """Indices of the samples to draw: the minimum and the maximum of each of ``buckets`` runs of samples.

    In time order, with the first and the last sample. A line through these points covers the same
    pixels as the line through all samples when ``buckets`` is at least the axes' width in pixels, so
    a chattering trace keeps its envelope. NaN samples are skipped; a bucket of NaN only stays a gap.
    Traces of at most ``2 * buckets`` samples are returned whole.
    """
    n = int(y.shape[0])
    if n <= 2 * max(buckets, 1):
        return np.arange(n)
    per = -(-n // buckets)
    nb = -(-n // per)
    pad = nb * per - n
    nan = np.isnan(y)
    lo_src = np.where(nan, np.inf, y)
    hi_src = np.where(nan, -np.inf, y)
    if pad:
        lo_src = np.concatenate([lo_src, np.full(pad, np.inf)])
        hi_src = np.concatenate([hi_src, np.full(pad, -np.inf)])
    lo = lo_src.reshape(nb, per).argmin(axis=1)
    hi = hi_src.reshape(nb, per).argmax(axis=1)
    base = np.arange(nb) * per
    idx = np.column_stack([base + np.minimum(lo, hi), base + np.maximum(lo, hi)]).ravel()
    idx = np.concatenate([[0], np.minimum(idx, n - 1), [n - 1]])
    return np.unique(idx)


def _trace(ax: Axes, t: FloatArray, y: FloatArray, style: dict[str, Any], pixels: int, **kw: Any) -> None:
    """y against t, thinned to its envelope at ``pixels``; ``kw``: more properties of the line (``label``, ...)."""
    idx = envelope_indices(y, pixels)
    ax.plot(t[idx], y[idx], label=kw.pop("label", None), **style, **kw)


def _window(t: FloatArray, lo: float, hi: float) -> slice:
    return slice(int(np.searchsorted(t, lo, "left")), int(np.searchsorted(t, hi, "right")))


def _new_figure(width: float, height: float) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=DPI, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _title(fig: Figure, data: ResultData, what: str) -> None:
    s = data.summary
    bits = [f"law {s['law']}" if "law" in s else None, f"scenario {s['scenario']}" if s.get("scenario") else None]
    status = data.status
    if len(status) > 70:
        status = status[:67] + "..."
    bits.append(f"status {status}")
    if data.nonfinite:
        bits.append(f"{data.nonfinite} non-finite values not drawn")
    color = "k" if status in ("ok", "unknown") else "C3"
    fig.suptitle(f"{data.label}: {what}\n" + ", ".join(b for b in bits if b), fontsize=11, color=color)


def _mark_time(ax: Axes, when: float | None, label: str | None = None) -> None:
    if when is not None:
        ax.axvline(when, label=label, **_MARK)


def _grid(n: int) -> tuple[int, int]:
    """(rows, columns) for n panels: one column up to 4, two up to 8, three up to 12, then four."""
    cols = 1 if n <= 4 else 2 if n <= 8 else 3 if n <= 12 else 4
    return -(-n // cols), cols


def _tlim(ax: Axes, t: FloatArray) -> None:
    if len(t) > 1 and t[-1] > t[0]:
        ax.set_xlim(t[0], t[-1])


# --------------------------------------------------------------------------- result figures


def states_figure(data: ResultData) -> Figure:
    """One panel per state (n axes, in a grid), the reference ``ref_<state>`` dashed where present."""
    n = data.n
    rows, cols = _grid(n)
    fig = _new_figure(WIDTH, max(3.0, 0.9 + 2.1 * rows))
    pixels = int(WIDTH * DPI / cols)
    axes: list[Axes] = []
    for i, name in enumerate(data.states):
        ax = fig.add_subplot(rows, cols, i + 1, sharex=axes[0] if axes else None)
        axes.append(ax)
        _trace(ax, data.t, data.x[:, i], _STATE, pixels, label=name)
        if data.ref is not None:
            _trace(ax, data.t, data.ref[:, i], _REF, pixels, label=f"ref_{name}")
            if i == 0:  # one legend: the panels' y labels name the states
                ax.legend(["state", "reference ref_<state>"], loc="upper right", fontsize=8)
        _settle_band(ax, data, i, name)
        ax.set_ylabel(_labelled(name, _units(data).get(name)))
        ax.grid(True, alpha=0.3)
        if i + cols >= n:  # the last panel of its column
            ax.set_xlabel("t [s]")
        else:
            ax.tick_params(labelbottom=False)
    _tlim(axes[0], data.t)
    verdict = data.summary.get("verdict")
    _title(fig, data, f"states ({n})" + (f", verdict {verdict}" if isinstance(verdict, str) else ""))
    return fig


def _units(data: ResultData) -> dict[str, str]:
    """``[plant] units`` as summary.json records them (empty where the spec gives none)."""
    u = data.summary.get("units")
    return {str(k): str(v) for k, v in u.items()} if isinstance(u, dict) else {}


def _settle_band(ax: Axes, data: ResultData, i: int, name: str) -> None:
    """CONTRACT.md 5.9: the state's settling band (about the reference where tracked) over the verdict's window."""
    per = data.summary.get("per_state")
    window = data.summary.get("settle_window")
    if not isinstance(per, dict) or not isinstance(per.get(name), dict) or not len(data.t):
        return
    band = per[name].get("band")
    if not isinstance(band, (int, float)) or not math.isfinite(band):
        return
    t = data.t
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    end = float(t[-1]) + dt
    start = end - float(window) if isinstance(window, (int, float)) else float(t[0])
    sel = t >= start - 1e-9 * max(1.0, abs(end))
    center = data.ref[sel, i] if data.ref is not None else np.zeros(int(sel.sum()))
    label = "settling band" if i == 0 else None
    ax.fill_between(t[sel], center - band, center + band, color="C2", alpha=0.25, lw=0, label=label)
    if i == 0:
        ax.legend(loc="upper right", fontsize=8)


def _early_end(t: FloatArray, event: float | None) -> float:
    """End of the window on the start of the run: 4 times the time to ``event`` (at least 40 samples),
    or a tenth of the horizon without one."""
    if not len(t):
        return 0.0
    if event is None:
        return float(t[0] + 0.1 * (t[-1] - t[0]))
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    return float(min(t[-1], t[0] + max(4 * (event - t[0]), 40 * dt)))


def sliding_figure(data: ResultData) -> Figure:
    """Per channel (a row each): s and sigma with +-epsilon on three panels.

    Left, the start of the run up to 4 reach_time (a tenth of the horizon if the band is never
    reached); middle, the whole horizon; right, zoomed on the band: t from reach_time to the end,
    sigma within +-1.3 epsilon, titled with max |sigma| there and in the second half of the run as shares
    of epsilon (without epsilon: t from a tenth of the horizon, scaled to the data).
    """
    if data.s is None or data.sigma is None:
        raise SpecError(f"{data.folder}: trajectory.csv has no s and sigma columns")
    m, t, eps = data.m, data.t, data.epsilon
    fig = _new_figure(WIDTH, max(3.6, 1.0 + 2.6 * m))
    ratios = [1.1, 2.0, 1.5]
    spec = fig.add_gridspec(m, 3, width_ratios=ratios)
    px = [int(r / sum(ratios) * WIDTH * DPI) for r in ratios]
    early = _window(t, float(t[0]) if len(t) else 0.0, _early_end(t, data.reach_time))
    start = data.reach_time if data.reach_time is not None else (_early_end(t, None) if len(t) else None)
    zoom_where = (
        "after reach_time"
        if data.reach_time is not None
        else "band never reached; t > t_final/10"
        if eps is not None
        else "t > t_final/10"
    )
    for j in range(m):
        first = fig.add_subplot(spec[j, 0])
        ax = fig.add_subplot(spec[j, 1])
        zoom = fig.add_subplot(spec[j, 2])
        for a, w, pixels in ((first, early, px[0]), (ax, slice(None), px[1])):
            _trace(a, t[w], data.sigma[w, j], _SIGMA, pixels, label=f"sigma{j + 1}")
            _trace(a, t[w], data.s[w, j], _S, pixels, label=f"s{j + 1}")
            _tlim(a, t[w])
        stats = _zoom_on_band(zoom, data, j, start, px[2])
        for a in (first, ax, zoom):
            _band_and_reach(a, eps, data.reach_time)
        if eps is not None:
            zoom.set_ylim(-BAND_ZOOM * eps, BAND_ZOOM * eps)
        zoom.set_title(f"sigma{j + 1}: {zoom_where}{stats}", fontsize=8.5)
        first.set_ylabel(f"s{j + 1}, sigma{j + 1}")
        ax.legend(loc="upper right", fontsize=8)
        if j == 0:
            first.set_title("start", fontsize=9)
            ax.set_title("whole run", fontsize=9)
        if j == m - 1:
            for a in (first, ax, zoom):
                a.set_xlabel("t [s]")
    what = "sliding variables s and sigma, " + (
        f"epsilon = {eps:g}" if eps is not None else f"no epsilon band ({data.epsilon_source})"
    )
    _title(fig, data, what)
    return fig


def _zoom_on_band(zoom: Axes, data: ResultData, j: int, start: float | None, pixels: int) -> str:
    """sigma_j from ``start`` to the end on ``zoom``; the title lines on its peaks, shares of epsilon ("" without)."""
    sigma, t, eps = data.sigma, data.t, data.epsilon
    assert sigma is not None  # sliding_figure refuses a result without sigma
    if start is None or not len(t):
        return ""
    w = _window(t, start, float(t[-1]))
    _trace(zoom, t[w], sigma[w, j], _SIGMA, pixels)
    _tlim(zoom, t[w])
    after = np.abs(sigma[w, j])
    late = np.abs(sigma[len(t) // 2 :, j])
    if eps is None or not (np.isfinite(after).any() and np.isfinite(late).any()):
        return ""
    peak, peak_late = float(np.nanmax(after)), float(np.nanmax(late))
    return (
        f"\nmax |sigma{j + 1}| {peak:.3g} = {100 * peak / eps:.3g} % of epsilon;"
        f"\nin the 2nd half {peak_late:.3g} = {100 * peak_late / eps:.3g} %"
    )


def _band_and_reach(a: Axes, eps: float | None, reach_time: float | None) -> None:
    """The +-epsilon band (where there is one), reach_time marked, and the grid, on a panel of sliding_figure."""
    if eps is not None:
        a.axhline(eps, label="±epsilon", **_BAND)
        a.axhline(-eps, **_BAND)
        a.axhspan(-eps, eps, color="C3", alpha=0.06)
    _mark_time(a, reach_time, "reach_time")
    a.grid(True, alpha=0.3)


def gain_figure(data: ResultData) -> Figure:
    """vhat (top) and mode as a step trace (bottom), switch_time marked; left the start of the run, right all of it.

    The start panel spans 4 switch_time (a tenth of the horizon without a switch). vhat is drawn on a
    log scale where it is positive and its 1st to 99th percentiles span more than 3 decades (a gain
    that adapts over decades), else linear.
    """
    if data.vhat is None and data.mode is None:
        raise SpecError(f"{data.folder}: trajectory.csv has no vhat and no mode column")
    t = data.t
    fig = _new_figure(WIDTH, 5.2)
    ratios = [1.0, 3.0]
    spec = fig.add_gridspec(2, 2, height_ratios=[3, 1], width_ratios=ratios)
    px = [int(r / sum(ratios) * WIDTH * DPI) for r in ratios]
    early = _window(t, float(t[0]) if len(t) else 0.0, _early_end(t, data.switch_time))
    logy = False
    if data.vhat is not None:
        fin = data.vhat[np.isfinite(data.vhat)]
        if fin.size and fin.min() > 0:  # the barrier gain dips towards 0 at each crossing of sigma = 0: not a reason
            lo, hi = np.quantile(fin, [0.01, 0.99])
            logy = bool(hi / lo > 1e3)
    for col, (w, pixels) in enumerate(((early, px[0]), (slice(None), px[1]))):
        ax = fig.add_subplot(spec[0, col])
        md = fig.add_subplot(spec[1, col], sharex=ax)
        if data.vhat is not None:
            _trace(ax, t[w], data.vhat[w], {"color": "C0", "lw": 0.8}, pixels, label="vhat")
            if logy:
                ax.set_yscale("log")
        if data.mode is not None:
            idx = envelope_indices(data.mode[w], pixels)
            md.plot(t[w][idx], data.mode[w][idx], drawstyle="steps-post", color="C4", lw=1.0)
            md.set_yticks([0, 1])
            md.set_ylim(-0.15, 1.15)
        for a in (ax, md):
            _mark_time(a, data.switch_time, "switch_time" if a is ax else None)
            a.grid(True, alpha=0.3)
        ax.tick_params(labelbottom=False)
        _tlim(ax, t[w])
        md.set_xlabel("t [s]")
        if col == 0:
            ax.set_ylabel("vhat")
            md.set_ylabel("mode")
            ax.set_title("start", fontsize=9)
        else:
            ax.legend(loc="upper right", fontsize=8)
            ax.set_title("whole run", fontsize=9)
    st = f"switch_time = {data.switch_time:g}" if data.switch_time is not None else "no switch"
    _title(fig, data, f"gain vhat and mode ({st})")
    return fig


def inputs_figure(data: ResultData) -> Figure:
    """Per input: applied u (and commanded ``ucmd`` where recorded) over the horizon, and the last samples held."""
    m, t = data.m, data.t
    fig = _new_figure(WIDTH, max(3.2, 0.9 + 2.4 * m))
    spec = fig.add_gridspec(m, 2, width_ratios=[3, 1])
    full_px = int(0.75 * WIDTH * DPI)
    tail = slice(max(0, len(t) - TAIL_SAMPLES), len(t))
    for j in range(m):
        ax = fig.add_subplot(spec[j, 0])
        zoom = fig.add_subplot(spec[j, 1])
        # the spec's input names (summary.json inputs); the CSV columns stay u1..um (CONTRACT.md section 4)
        names = data.summary.get("inputs")
        uname = str(names[j]) if isinstance(names, list) and len(names) == m else f"u{j + 1}"
        if data.ucmd is not None:
            cname = f"ucmd{j + 1} (commanded)" if uname == f"u{j + 1}" else f"{uname} commanded (ucmd{j + 1})"
            _trace(ax, t, data.ucmd[:, j], _COMMANDED, full_px, label=cname)
            zoom.plot(t[tail], data.ucmd[tail, j], drawstyle="steps-post", **_COMMANDED)
        _trace(ax, t, data.u[:, j], _APPLIED, full_px, label=uname + (" (applied)" if data.ucmd is not None else ""))
        zoom.plot(t[tail], data.u[tail, j], drawstyle="steps-post", **_APPLIED)
        ax.set_ylabel(_labelled(uname, _units(data).get(uname)))
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncols=2, fontsize=8, frameon=False, borderaxespad=0.2)
        _tlim(ax, t)
        _tlim(zoom, t[tail])
        zoom.set_title(f"last {tail.stop - tail.start} samples (held)", fontsize=9)
        for a in (ax, zoom):
            a.grid(True, alpha=0.3)
        if j == m - 1:
            ax.set_xlabel("t [s]")
            zoom.set_xlabel("t [s]")
    peak = data.summary.get("peak_abs_u")
    extra = f", peak |u| = {peak:.4g}" if isinstance(peak, (int, float)) else ""
    _title(fig, data, f"control input ({m}){extra}")
    return fig


def result_figures(data: ResultData) -> dict[str, Figure]:
    """The figures of :func:`plot_result` by file stem; a figure whose columns are absent is left out."""
    out: dict[str, Figure] = {"states": states_figure(data)}
    if data.s is not None and data.sigma is not None:
        out["sliding"] = sliding_figure(data)
    else:
        log.info("%s: no s/sigma columns; sliding.png not drawn", data.folder)
    if data.vhat is not None or data.mode is not None:
        out["gain"] = gain_figure(data)
    else:
        log.info("%s: no vhat/mode columns; gain.png not drawn", data.folder)
    out["inputs"] = inputs_figure(data)
    if data.est is not None:
        out["estimates"] = estimates_figure(data)
    return out


def estimates_figure(data: ResultData) -> Figure:
    """CONTRACT.md 5.10: one panel per estimate ``est_<coordinate>`` of the observer; the state of the same
    name (the measured output, and its derivatives where they are states) dashed under it."""
    assert data.est is not None
    n = len(data.est_names)
    rows, cols = _grid(n)
    fig = _new_figure(WIDTH, max(3.0, 0.9 + 2.1 * rows))
    pixels = int(WIDTH * DPI / cols)
    axes: list[Axes] = []
    for i, name in enumerate(data.est_names):
        ax = fig.add_subplot(rows, cols, i + 1, sharex=axes[0] if axes else None)
        axes.append(ax)
        _trace(ax, data.t, data.est[:, i], _STATE, pixels, label=name)
        state = name[len("est_") :]
        if state in data.states:
            _trace(ax, data.t, data.x[:, data.states.index(state)], _REF, pixels, label=state)
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
        if i + cols >= n:
            ax.set_xlabel("t")
        else:
            ax.tick_params(labelbottom=False)
    _tlim(axes[0], data.t)
    _title(fig, data, f"observer estimates ({n}): Levant's differentiator in the controller")
    return fig


# --------------------------------------------------------------------------- sweep figures


def metrics_figure(data: SweepData, metrics: Sequence[str] = SWEEP_METRICS) -> Figure | None:
    """A histogram per metric (runs with status ok), median dashed; log bins where a metric spans > 2 decades.

    Metrics absent from runs.csv or empty in every run are skipped; None if none is left.
    """
    present = [(k, *data.numbers(k)) for k in metrics if k in data.columns]
    present = [p for p in present if p[1].size]
    if not present:
        return None
    rows, cols = -(-len(present) // 3), min(3, len(present))
    fig = _new_figure(WIDTH if cols > 1 else 6.0, 0.9 + 2.8 * rows)
    for i, (name, vals, empty) in enumerate(present):
        ax = fig.add_subplot(rows, cols, i + 1)
        lo, hi = float(vals.min()), float(vals.max())
        if lo > 0 and hi / lo > 100:
            bins: Any = np.geomspace(lo, hi, 31)
            ax.set_xscale("log")
        elif hi > lo:
            bins = min(40, max(5, int(np.histogram_bin_edges(vals, "auto").size - 1)))
        else:
            pad = abs(lo) * 0.05 or 0.5
            bins = np.linspace(lo - pad, hi + pad, 6)
        ax.hist(vals, bins=bins, color="C0", alpha=0.8, edgecolor="white", linewidth=0.4)
        if ax.get_xscale() == "linear":
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        med = float(np.median(vals))
        ax.axvline(med, color="k", ls="--", lw=1.0, label=f"median {med:.4g}")
        ax.legend(loc="upper right", fontsize=8)
        ax.set_xlabel(_labelled(name, unit_of(name, *_sweep_names(data))))
        ax.set_ylabel("runs")
        ax.grid(True, alpha=0.3)
        note = f", {empty} without a value" if empty else ""
        ax.set_title(f"{name}: n = {vals.size}{note}\nmin {lo:.4g}, max {hi:.4g}", fontsize=9)
    which = "runs with status ok" if "status" in data.columns else "all runs"
    fig.suptitle(f"{_sweep_label(data)}: metrics of {data.runs} runs ({which})", fontsize=11)
    return fig


# runs.csv columns that are results of a run, not its inputs (the rest, but run and noise_seed, are inputs)
_RESULT_COLUMNS = frozenset(SWEEP_METRICS) | {"status", "verdict", "failed_at", "guard_events", "guard_episodes",
                                              "scenario", "law", "run", "noise_seed"}  # fmt: skip
_RESULT_PREFIXES = ("final_state_", "final_error_")
#: how each verdict (CONTRACT.md 5.9) is drawn in the scatter figures
_VERDICT_STYLE: dict[str, dict[str, Any]] = {
    "settled": {"color": "C2", "marker": "o"},
    "not settled": {"color": "C1", "marker": "^"},
    "diverged": {"color": "C3", "marker": "x"},
    "failed": {"color": "k", "marker": "s"},
}
#: units of the metrics that do not depend on the plant's
_METRIC_UNITS = {"reach_time": "s", "switch_time": "s", "saturated_fraction": "share of samples"}


def _sweep_names(data: SweepData) -> tuple[dict[str, str], list[str], list[str]]:
    """``[plant] units``, the states and the inputs as sweep.json records them (the states from the
    ``final_state_<state>`` columns of runs.csv where it does not)."""
    sm = data.summary
    u, st, inp = sm.get("units"), sm.get("states"), sm.get("inputs")
    units = {str(k): str(v) for k, v in u.items()} if isinstance(u, dict) else {}
    states = [str(v) for v in st] if isinstance(st, list) else [
        c[len("final_state_") :] for c in data.columns if c.startswith("final_state_")]  # fmt: skip
    inputs = [str(v) for v in inp] if isinstance(inp, list) else []
    return units, states, inputs


def varied_columns(data: SweepData) -> list[str]:
    """The inputs of the runs that vary: columns of runs.csv that are not results (nor ``run``, ``noise_seed``),
    with at least two distinct finite values, in the table's order."""
    out = []
    for name, col in data.columns.items():
        if name in _RESULT_COLUMNS or name.startswith(_RESULT_PREFIXES):
            continue
        vals = np.array([_float(v) for v in col], float)
        vals = vals[np.isfinite(vals)]
        if vals.size and np.unique(vals).size >= 2:
            out.append(name)
    return out


def _common(units: dict[str, str], names: Sequence[str]) -> str | None:
    """The unit all of ``names`` share, None where one has none or they differ."""
    got = {units.get(n) for n in names}
    return next(iter(got)) if len(got) == 1 and None not in got else None


def unit_of(column: str, units: dict[str, str], states: Sequence[str], inputs: Sequence[str]) -> str | None:
    """The unit of a runs.csv column from ``[plant] units`` (sweep.json ``units``), None where none is known.

    Inputs: ``x0_<state>``, ``true_plant.<p>``, ``plant.<p>`` or a bare parameter name, ``scenario.u_max_<input>``
    and ``scenario.du_max_<input>`` (or numbered from 1: the input's unit, per sample for du_max), ``scenario.dt``,
    ``scenario.t_final``, ``scenario.actuator_tau_<input>`` (s), ``scenario.delay`` (samples),
    ``disturbance_amplitude`` and ``disturbance_frequency`` (factors of the scenario's). Metrics: reach and
    switch times (s), iae and ise (the states' common unit times s, squared for ise), the input metrics (the
    inputs' common unit), max_abs_sigma_after_switch (the unit of x2, the last m states), ``final_state_<state>``,
    ``final_error_<state>``.
    """
    fixed = _fixed_unit(column)
    if fixed is not None:
        return fixed
    named, unit = _named_unit(column, units, states, inputs)
    if named:
        return unit
    xs, us = _common(units, states), _common(units, inputs) if inputs else None
    x2 = _common(units, states[len(states) - len(inputs) :]) if inputs else None
    return {
        "iae": None if xs is None else f"{xs}·s",
        "ise": None if xs is None else f"{_squared(xs)}·s",
        "control_energy": None if us is None else f"{_squared(us)}·s",
        "control_total_variation": us,
        "peak_abs_u": us,
        "max_abs_sigma_after_switch": x2,
    }.get(column)


def _fixed_unit(column: str) -> str | None:
    """The unit of a column that has the same one in every spec (times, factors, samples), None for the others."""
    if column in _METRIC_UNITS:
        return _METRIC_UNITS[column]
    if column.startswith("disturbance_"):
        return "factor"
    if column in ("scenario.dt", "scenario.t_final") or column.startswith("scenario.actuator_tau"):
        return "s"
    return "samples" if column == "scenario.delay" else None


def _named_unit(
    column: str, units: dict[str, str], states: Sequence[str], inputs: Sequence[str]
) -> tuple[bool, str | None]:
    """Whether ``column`` names a state (x0_, final_state_, final_error_), an input's limit or a parameter, and
    then its unit (None where the spec gives none)."""
    for prefix in ("x0_", *_RESULT_PREFIXES):
        if column.startswith(prefix) and column[len(prefix) :] in states:
            return True, units.get(column[len(prefix) :])
    for prefix in ("scenario.u_max_", "scenario.du_max_"):
        rest = column[len(prefix) :]
        if column.startswith(prefix) and (rest in inputs or (rest.isdigit() and 1 <= int(rest) <= len(inputs))):
            u = units.get(rest if rest in inputs else inputs[int(rest) - 1])
            return True, None if u is None else u + (" per sample" if "du_max" in prefix else "")
    for prefix in ("true_plant.", "plant.", ""):
        if column.startswith(prefix) and column[len(prefix) :] in units and column[len(prefix) :] not in states:
            return True, units[column[len(prefix) :]]
    return False, None


def _squared(unit: str) -> str:
    """``N`` -> ``N²``, ``rad/s`` -> ``(rad/s)²``."""
    return f"{unit}²" if unit.isalnum() else f"({unit})²"


def _labelled(column: str, unit: str | None) -> str:
    return f"{column} [{unit}]" if unit else column


def _file_stem(name: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in name)


def scatter_figure(data: SweepData, variable: str, metrics: Sequence[str] = SWEEP_METRICS) -> Figure | None:
    """Each metric (and each state's final value) against one varied input of the runs, a marker per verdict.

    Runs without a finite value of the metric or the variable are left out (a panel says how many). Axes are
    labelled with the column names and the units of ``[plant] units`` where known (:func:`unit_of`). The y
    axis is logarithmic where a metric is positive and spans more than two decades. None where no metric has
    a value.
    """
    units, states, inputs = _sweep_names(data)
    per_state = [c for c in data.columns if c.startswith("final_error_")] or [
        c for c in data.columns if c.startswith("final_state_")
    ]
    names = [k for k in (*metrics, *per_state) if k in data.columns]
    xv = np.array([_float(v) for v in data.columns.get(variable, [])], float)
    verdicts = data.columns.get("verdict")
    status = data.columns.get("status")
    if verdicts is not None:
        kinds = [v or (_status_class(status[i]) if status else "") for i, v in enumerate(verdicts)]
    else:
        kinds = [("settled" if s == "ok" else _status_class(s)) if status else "" for s in (status or [""] * len(xv))]
    panels = []
    for name in names:
        yv = np.array([_float(v) for v in data.columns[name]], float)
        good = np.isfinite(xv) & np.isfinite(yv)
        if good.any():
            panels.append((name, yv, good))
    if not panels:
        return None
    rows, cols = -(-len(panels) // 3), min(3, len(panels))
    fig = _new_figure(WIDTH if cols > 1 else 6.0, 0.9 + 2.8 * rows)
    xlabel = _labelled(variable, unit_of(variable, units, states, inputs))
    order = [*_VERDICT_STYLE, *sorted(set(kinds) - set(_VERDICT_STYLE))]
    for i, (name, yv, good) in enumerate(panels):
        ax = fig.add_subplot(rows, cols, i + 1)
        for kind in order:
            sel = good & np.array([k == kind for k in kinds], bool)
            if not sel.any():
                continue
            style = _VERDICT_STYLE.get(kind, {"color": "C7", "marker": "."})
            ax.scatter(xv[sel], yv[sel], s=14, alpha=0.7, linewidths=0.8, label=f"{kind or 'no verdict'} ({sel.sum()})",
                       rasterized=bool(sel.sum() > 2000), **style)  # fmt: skip
        vals = yv[good]
        if vals.min() > 0 and vals.max() / vals.min() > 100:
            ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel(_labelled(name, unit_of(name, units, states, inputs)))
        ax.grid(True, alpha=0.3)
        left = int((~good).sum())
        ax.set_title(f"{name}" + (f" ({left} runs without a value)" if left else ""), fontsize=9)
        if i == 0:
            ax.legend(loc="best", fontsize=8, title="verdict" if verdicts is not None else "status",
                      title_fontsize=8)  # fmt: skip
    fig.suptitle(f"{_sweep_label(data)}: the metrics of {data.runs} runs against {xlabel}", fontsize=11)
    return fig


def _status_class(status: str) -> str:
    """``ok``, or the status up to its first colon (``failed: state x is not finite ...`` -> ``failed``)."""
    return status.split(":", 1)[0].strip() or "(empty)"


def status_figure(data: SweepData) -> Figure | None:
    """Runs counted by status, ``failed: ...`` grouped by the word before the colon; None without status or runs."""
    status = data.columns.get("status")
    if not status:
        return None
    counts = Counter(_status_class(s) for s in status)
    details = Counter(s for s in status if s != _status_class(s))
    if details:
        log.debug("sweep statuses: %s", dict(details.most_common(10)))
    names = sorted(counts, key=lambda k: (k != "ok", -counts[k], k))
    fig = _new_figure(7.0, 1.4 + 0.45 * len(names))
    ax = fig.add_subplot(1, 1, 1)
    ypos = np.arange(len(names))
    colors = ["C2" if k == "ok" else "C3" if k == "failed" else "C7" for k in names]
    bars = ax.barh(ypos, [counts[k] for k in names], color=colors)
    ax.bar_label(bars, labels=[f"{counts[k]} ({100 * counts[k] / len(status):.3g} %)" for k in names], padding=3)
    ax.set_yticks(ypos, labels=names)
    ax.invert_yaxis()
    ax.set_xlabel("runs")
    ax.set_xlim(0, max(counts.values()) * 1.25)
    ax.grid(True, axis="x", alpha=0.3)
    fig.suptitle(f"{_sweep_label(data)}: {len(status)} runs by status", fontsize=11)
    return fig


def _sweep_label(data: SweepData) -> str:
    parts = data.folder.resolve().parts
    return "/".join(parts[-2:]) if len(parts) >= 2 else str(data.folder)


def sweep_figures(data: SweepData) -> dict[str, Figure]:
    """The figures of :func:`plot_sweep` by file stem."""
    out: dict[str, Figure] = {}
    fig = metrics_figure(data)
    if fig is not None:
        out["sweep_metrics"] = fig
    else:
        log.info("%s: no metric of %s with a value; sweep_metrics.png not drawn", data.folder, list(SWEEP_METRICS))
    fig = status_figure(data)
    if fig is not None:
        out["sweep_status"] = fig
    for variable in varied_columns(data):  # each metric against each varied input
        fig = scatter_figure(data, variable)
        if fig is not None:
            out[f"sweep_vs_{_file_stem(variable)}"] = fig
    return out


# --------------------------------------------------------------------------- writing


def _out_folder(default: Path, out_dir: str | os.PathLike[str] | None) -> Path:
    out = Path(out_dir) if out_dir is not None else default / "figures"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SmcgenIOError(f"cannot write figures to {out}: {exc.strerror or exc}") from None
    if not os.access(out, os.W_OK):
        raise SmcgenIOError(f"cannot write figures to {out}: not writable")
    return out


def _write(figures: dict[str, Figure], out: Path) -> list[Path]:
    paths = []
    for stem, fig in figures.items():
        path = out / f"{stem}.png"
        t0 = time.perf_counter()
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=DPI)
        try:
            atomic_write(path, buf.getvalue())
        except OSError as exc:
            raise SmcgenIOError(f"cannot write {path}: {exc.strerror or exc}") from None
        log.debug("%s written in %.2f s", path, time.perf_counter() - t0)
        paths.append(path)
    return paths


def plot_result(result_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None) -> list[Path]:
    """PNG figures of a ``smcgen simulate`` result folder (default ``RESULT_DIR/figures``); returns their paths.

    ``states.png``, ``sliding.png``, ``gain.png``, ``inputs.png`` (see the module docstring; a figure
    whose columns are absent is left out). Traces are decimated to the min/max of each pixel column
    (:func:`envelope_indices`): 10**6 rows plot in a few seconds, mostly spent reading the CSV.
    Raises :class:`~smcgen.core.errors.SpecError` if the folder holds no readable trajectory.csv,
    :class:`~smcgen.core.errors.SmcgenIOError` if ``out_dir`` cannot be written.
    """
    folder = Path(result_dir)
    if not (folder / "trajectory.csv").is_file():
        raise SpecError(f"{folder}: no trajectory.csv; expected a result folder of `smcgen simulate`")
    out = _out_folder(folder, out_dir)
    data = load_result(folder)
    return _write(result_figures(data), out)


def plot_sweep(sweep_dir: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None) -> list[Path]:
    """PNG figures of a ``smcgen sweep`` folder (default ``SWEEP_DIR/figures``); returns their paths.

    ``sweep_metrics.png`` (a histogram per metric), ``sweep_status.png`` (runs by status), and per varied input
    of the runs ``sweep_vs_<variable>.png`` (:func:`scatter_figure`).

    Metrics absent from runs.csv or empty in every run are skipped. Errors as :func:`plot_result`.
    """
    folder = Path(sweep_dir)
    if not (folder / "runs.csv").is_file():
        raise SpecError(f"{folder}: no runs.csv; expected a result folder of `smcgen sweep`")
    out = _out_folder(folder, out_dir)
    data = load_sweep(folder)
    return _write(sweep_figures(data), out)


def plot(path: str | os.PathLike[str], out_dir: str | os.PathLike[str] | None = None) -> list[Path]:
    """Figures of a folder by what it holds: trajectory.csv -> :func:`plot_result`, runs.csv -> :func:`plot_sweep`.

    A folder with both gets both (the file names differ). Raises :class:`~smcgen.core.errors.SpecError`
    for a folder with neither (or a path that is not a folder), :class:`~smcgen.core.errors.SmcgenIOError`
    for an output folder that cannot be written.
    """
    folder = Path(path)
    has_traj, has_runs = (folder / "trajectory.csv").is_file(), (folder / "runs.csv").is_file()
    if not folder.is_dir() or not (has_traj or has_runs):
        found = "not a folder" if not folder.is_dir() else "neither file"
        raise SpecError(
            f"{folder}: {found}; expected a result folder holding trajectory.csv (smcgen simulate) "
            "or runs.csv (smcgen sweep)"
        )
    paths: list[Path] = []
    if has_traj:
        paths += plot_result(folder, out_dir)
    if has_runs:
        paths += plot_sweep(folder, out_dir)
    return paths
