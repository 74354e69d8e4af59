"""Figures 2-10 of the paper's section 4: the proposed law against the reference method of [1].

matplotlib with the Agg backend; each figure is written as PNG and PDF, one file per figure, the figure
number in the name (``fig02_states.png`` ... ``fig10_control_43.png``).  The dense, chattering traces are
min/max-decimated and rasterized in the PDF so that the files stay small.  Every function takes a
:class:`FigureData` (the runs' :class:`smcgen.engines.simulator.SimulationResult` objects and the disturbances)
and returns a figure; nothing is computed here that is not in the results.

Readability rules (issue 26 item 6): no inset covers data (the zooms are panels of their own; the one inset,
the v_a phase of Figure 5, sits in space kept free above the data), legends go below the axes, the 5-10 s
window of the abrupt change is shaded in the (b) panels, the disturbance w(t) has a panel in Figures 2, 7
and 10, and Figure 10 marks its largest spike with the barrier gain and |sigma| there.  Held signals (u,
the gain) are drawn as stairs in the sample-by-sample zooms; a full-horizon trace that oscillates within
a pixel column is drawn as its min/max envelope (light fill) with its bin mean as the line, so that no panel
is a wall of colour; [1] is a thin line on top of the wide proposed one, so both show where they coincide;
every panel has its time axis labelled; Figure 5 draws the gains against |w(t)| (the estimate of the bound).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

__all__ = ["FIGURES", "FigureData", "minmax_decimate", "write_figure"]

# thick below, thin on top: where the two traces coincide the thin [1] runs inside the wide proposed one
PROPOSED = {"color": "C0", "lw": 1.6, "label": "proposed (21)-(24)", "zorder": 2}
REFERENCE = {"color": "C3", "lw": 0.7, "label": "reference [1]", "zorder": 3}
ABS_W = {"color": "0.25", "lw": 0.9, "ls": ":", "label": r"$|w(t)|$", "zorder": 4}
DISTURBANCE = {"color": "0.35", "lw": 0.9, "label": "disturbance w(t)"}
SHADE = {"color": "0.88", "zorder": 0, "lw": 0}
STATE_SYMBOLS = ("x", "y", "z")
DPI = 110
REACH_ZOOM = (0.0, 0.1)  # s, the reaching phase
CHATTER_ZOOM = 0.02  # s, width of the sample-by-sample zoom of u
BAND_ZOOM = 1.2  # the y-zoom of s and sigma spans +-BAND_ZOOM epsilon
BINS = 1500  # min/max bins of a full-horizon trace (more than the axes' width in pixels)
MEAN_BINS = 400  # bins of the mean line of a full-horizon trace (50 ms at 1 ms over 20 s: it averages the noise)


@dataclass(frozen=True)
class FigureData:
    """What the figures draw: (proposed, reference) per scenario, w(t_k) per scenario, the window, epsilon."""

    pairs: dict[str, tuple[Any, Any]]
    disturbance: dict[str, np.ndarray]
    window: tuple[float, float]
    epsilon: float


def minmax_decimate(t: np.ndarray, y: np.ndarray, bins: int = BINS) -> tuple[np.ndarray, np.ndarray]:
    """Per-bin minimum and maximum of ``y``, in time order (what a line of ``bins`` pixels can show).

    A chattering trace drawn through all its samples and through these
    points looks the same at the figure's resolution, at a fraction of the
    drawing time.  Short traces are returned unchanged.
    """
    n = len(t)
    if n <= 2 * bins:
        return t, y
    per = -(-n // bins)
    pad = per * bins - n
    tb = np.concatenate([t, np.full(pad, t[-1])]).reshape(bins, per)
    yb = np.concatenate([y, np.full(pad, y[-1])]).reshape(bins, per)
    i_lo, i_hi = yb.argmin(axis=1), yb.argmax(axis=1)
    first = np.minimum(i_lo, i_hi)
    second = np.maximum(i_lo, i_hi)
    rows = np.arange(bins)
    tt = np.column_stack([tb[rows, first], tb[rows, second]]).ravel()
    yy = np.column_stack([yb[rows, first], yb[rows, second]]).ravel()
    return tt, yy


def envelope(t: np.ndarray, y: np.ndarray, bins: int = BINS) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-bin time, minimum, maximum and mean of ``y`` (short traces: the samples themselves, three times)."""
    n = len(t)
    if n <= 2 * bins:
        return t, y, y, y
    per = -(-n // bins)
    per += per % 2  # an even bin: the mean of a period-2 chattering is its centre, not a parity artefact
    full = (n // per) * per
    tb = t[:full].reshape(-1, per)
    yb = y[:full].reshape(-1, per)
    tt, lo, hi, mean = tb.mean(axis=1), yb.min(axis=1), yb.max(axis=1), yb.mean(axis=1)
    if full < n:
        rest = y[full:]
        tt = np.append(tt, t[full:].mean())
        lo, hi, mean = np.append(lo, rest.min()), np.append(hi, rest.max()), np.append(mean, rest.mean())
    return tt, lo, hi, mean


def _line(ax: Any, t: Any, y: Any, style: dict[str, Any], label: str | None = None) -> None:
    """A full-horizon trace: its per-bin mean as the line and, where it oscillates within a bin (the
    sampling chattering, the noise), the band from the bin's minimum to its maximum as a light envelope, so
    that a chattering trace is not a wall of colour and two traces on one axes stay visible."""
    kw = dict(style)
    if label is not None:
        kw["label"] = label
    t, y = np.asarray(t, float), np.asarray(y, float)
    tt, lo, hi, _mean = envelope(t, y)
    tm, _lo, _hi, mean = envelope(t, y, MEAN_BINS)
    spread = hi - lo
    scale = float(np.max(np.abs(y))) if y.size else 0.0
    if scale > 0 and float(np.max(spread)) > 0.05 * scale:
        ax.fill_between(tt, lo, hi, color=kw.get("color"), alpha=0.2, lw=0, rasterized=True, zorder=1)
        # the oscillation's centre (the envelope shows the rest); the reaching phase sample by sample, so that the
        # line starts at the initial value and the transient is not averaged away
        head = t < t[0] + REACH_ZOOM[1]
        tail = tm >= t[0] + REACH_ZOOM[1]
        ax.plot(np.concatenate([t[head], tm[tail]]), np.concatenate([y[head], mean[tail]]), rasterized=True, **kw)
    else:
        ax.plot(*minmax_decimate(t, y), rasterized=True, **kw)  # a smooth trace: every extreme drawn


def _window_lines(
    ax: Any, t: np.ndarray, series: Sequence[tuple[Any, dict[str, Any]]], window: tuple[float, float], *, held: bool
) -> None:
    """The samples in ``window``; ``held``: a signal held over each sample (u, the gain), drawn as stairs with
    its samples marked."""
    lo, hi = window
    sel = (t >= lo) & (t <= hi)
    for y, style in series:
        kw = dict(style)
        if held:
            kw["drawstyle"] = "steps-post"
            kw.update(marker=".", ms=2.5)
        ax.plot(t[sel], np.asarray(y)[sel], **kw)
    ax.set_xlim(lo, hi)


def _shade(ax: Any, data: FigureData) -> None:
    """The abrupt change's window, behind the data, without changing the x limits."""
    lim = ax.get_xlim()
    ax.axvspan(*data.window, label=f"abrupt change, {data.window[0]:g}–{data.window[1]:g} s", **SHADE)
    ax.set_xlim(lim)


def _legend(fig: Any, axes: Sequence[Any], ncol: int = 4) -> None:
    """One legend for the figure, below the axes, from the labelled artists of ``axes`` (no duplicates)."""
    seen: dict[str, Any] = {}
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if not lab.startswith("_"):
                seen.setdefault(lab, h)
    if seen:
        fig.legend(
            list(seen.values()), list(seen), loc="lower center", ncol=min(ncol, len(seen)), fontsize=7, frameon=False
        )


def _finish(fig: Any, title: str, legend_rows: int = 1) -> None:
    for ax in fig.axes:
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=7)
        ax.tick_params(axis="x", labelbottom=True)  # every panel its own time axis
        ax.set_xlabel("t (s)", fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, 0.035 * legend_rows + 0.01, 1, 0.97))


def _scenario_title(res: Any) -> str:
    name: str = res.scenario
    titles = {
        "nominal": "4.2, nominal",
        "noise": "measurement noise (4.3)",
        "abrupt": "abrupt change of w for 5 < t < 10 s (4.3)",
        "noise_abrupt": "noise and abrupt change",
    }
    return titles.get(name, name)


# -- panels: one axes, one scenario, proposed vs reference ---------------------------------------


def _states(axes: Sequence[Any], prop: Any, ref: Any) -> None:
    for i, ax in enumerate(axes):
        sym = prop.states[i] if i < len(prop.states) else STATE_SYMBOLS[i]
        _line(ax, prop.t, prop.x[:, i], PROPOSED)
        _line(ax, ref.t, ref.x[:, i], REFERENCE)
        ax.set_ylabel(f"${sym}(t)$", fontsize=8)


def _disturbance(ax: Any, res: Any, w: np.ndarray) -> None:
    _line(ax, res.t, w[:, 0], DISTURBANCE)
    ax.set_ylabel("$w(t)$", fontsize=8)


def _surface(  # noqa: PLR0913  the three panels, the two runs, the data, the kind of surface and its shading
    axes: Sequence[Any], prop: Any, ref: Any, data: FigureData, *, kind: str, shade: bool = False
) -> None:
    """Three panels of s (or sigma): the full horizon, the reaching phase, the band with the y-axis scaled to it."""
    full, reach, band = axes
    if kind == "s":
        yp, yr = prop.s[:, 0], ref.s[:, 0]
        lp, lr = "$s$ (4), proposed", r"$\zeta = Gx_1$, reference [1] (its analogue of $s$)"
        ylab = r"$s$,  $\zeta$"
    else:
        yp, yr = prop.sigma[:, 0], ref.sigma[:, 0]
        lp, lr = r"$\sigma$ (12), proposed", r"$\sigma_r$, reference [1]"
        ylab = r"$\sigma$,  $\sigma_r$"
    sp_, sr_ = dict(PROPOSED, label=lp), dict(REFERENCE, label=lr)
    for ax in (full, band):
        _line(ax, prop.t, yp, sp_)
        _line(ax, ref.t, yr, sr_)
        ax.set_xlim(prop.t[0], prop.t[-1])
    _window_lines(reach, prop.t, [(yp, sp_), (yr, sr_)], REACH_ZOOM, held=False)
    eps = data.epsilon
    lines = (full, reach, band) if kind == "sigma" else ()
    for ax in lines:
        for sgn in (1, -1):
            ax.axhline(sgn * eps, color="k", ls=":", lw=0.8, label=r"$\pm\varepsilon$ (24)" if sgn > 0 else None)
    band.set_ylim(-BAND_ZOOM * eps, BAND_ZOOM * eps)
    full.set_ylabel(ylab, fontsize=8)
    full.set_title("full horizon", fontsize=7, pad=2)
    reach.set_title(f"reaching phase, {REACH_ZOOM[0]:g}–{REACH_ZOOM[1]:g} s", fontsize=7, pad=2)
    band.set_title(f"the quasi-sliding band: y-axis ±{BAND_ZOOM:g} ε", fontsize=7, pad=2)
    reach.set_xlabel("t (s)", fontsize=7)
    band.set_xlabel("t (s)", fontsize=7)
    if shade:
        _shade(full, data)
        _shade(band, data)


def _u_zoom(ax: Any, prop: Any, ref: Any) -> None:
    t_mid = prop.t[int(len(prop.t) * 0.375)]  # 7.5 s of 20: inside the abrupt change of 4.3
    window = (t_mid, t_mid + CHATTER_ZOOM)
    _window_lines(ax, prop.t, [(prop.u[:, 0], PROPOSED), (ref.u[:, 0], REFERENCE)], window, held=True)
    ax.set_title(f"sample by sample (held: stairs), {window[0]:.4g}–{window[1]:.4g} s", fontsize=7, pad=2)
    ax.set_ylabel("$u$", fontsize=8)


def _mark_spike(ax: Any, res: Any, eps: float) -> None:
    """Mark the largest |u| where it is a spike of the barrier gain (much larger than the chattering)."""
    au = np.abs(res.u[:, 0])
    k = int(np.argmax(au))
    if au[k] < 2 * np.percentile(au, 99):
        return
    ns = float(np.linalg.norm(res.sigma[k]))
    t_end = float(res.t[-1])
    tx = res.t[k] + 0.2 * t_end if res.t[k] < 0.5 * t_end else res.t[k] - 0.45 * t_end
    ax.annotate(
        f"v̂ = v_psb = {res.vhat[k]:.0f} at |σ| = {ns:.4f}\n(ε − |σ| = {eps - ns:.1e}): noise puts σ near ε",
        xy=(res.t[k], res.u[k, 0]),
        xytext=(tx, 0.7 * res.u[k, 0]),
        fontsize=7,
        arrowprops={"arrowstyle": "->", "lw": 0.7},
        va="center",
    )


# -- figures ---------------------------------------------------------------------------------


def fig02_states(data: FigureData) -> Any:
    prop, ref = data.pairs["nominal"]
    fig, axes = plt.subplots(4, 1, figsize=(7, 7), sharex=True, height_ratios=(1, 1, 1, 0.6))
    _states(axes[:3], prop, ref)
    _disturbance(axes[3], prop, data.disturbance["nominal"])
    axes[-1].set_xlim(prop.t[0], prop.t[-1])
    _legend(fig, axes)
    _finish(fig, "Figure 2. State trajectories (4.2)")
    return fig


def _surface_figure(data: FigureData, kind: str, title: str) -> Any:
    fig = plt.figure(figsize=(8, 5.5))
    gs = fig.add_gridspec(2, 2, height_ratios=(1.2, 1))
    axes = [fig.add_subplot(gs[0, :]), fig.add_subplot(gs[1, 0]), fig.add_subplot(gs[1, 1])]
    _surface(axes, *data.pairs["nominal"], data, kind=kind)
    _legend(fig, axes)
    _finish(fig, title)
    return fig


def fig03_surface_s(data: FigureData) -> Any:
    return _surface_figure(data, "s", "Figure 3. Nonlinear sliding surface (4.2)")


def fig04_surface_sigma(data: FigureData) -> Any:
    return _surface_figure(data, "sigma", "Figure 4. Nonsingular terminal sliding surface (4.2)")


def fig05_gains(data: FigureData) -> Any:
    """v̂ and [1]'s k against |w(t)|: the estimate of the disturbance bound (section 3.3), in 4.2 and with the
    abrupt change of 4.3 (b)."""
    fig, axes = plt.subplots(2, 1, figsize=(7, 6.4))
    lp = r"$\hat v$ (22): $v_a$ (23) until $\bar t$, then $v_{psb}$ (24)"
    lr = r"$k$, adaptive gain of [1] ($\dot k = \mathrm{rate}\,|\sigma_r|$)"
    for ax, scen in zip(axes, ("nominal", "abrupt"), strict=True):
        prop, ref = data.pairs[scen]
        aw = np.linalg.norm(np.asarray(data.disturbance[scen], float).reshape(len(prop.t), -1), axis=1)
        _line(ax, prop.t, prop.vhat, PROPOSED, lp)
        _line(ax, ref.t, ref.vhat, REFERENCE, lr)
        _line(ax, prop.t, aw, ABS_W)
        sw = prop.t[prop.switched > 0.5]
        t_bar = float(sw[0]) if sw.size else None
        if t_bar is not None:
            ax.axvline(t_bar, color="k", ls="-.", lw=0.8, label=r"$\bar t$ (switch of (22))")
        ax.set_xlim(prop.t[0], prop.t[-1])
        ax.set_ylabel(r"$\hat v$,  $k$,  $|w|$", fontsize=8)
        ax.set_title(f"{_scenario_title(prop)}: the gain against the disturbance it must cover", fontsize=8, pad=2)
        if scen == "abrupt":
            _shade(ax, data)
            continue
        top = float(max(np.max(prop.vhat), np.max(ref.vhat), np.max(aw)))
        ax.set_ylim(0, top / 0.5)  # the data in the lower half: the inset's place above it stays empty
        hi = 3 * t_bar if t_bar else REACH_ZOOM[1]
        ins = ax.inset_axes((0.08, 0.56, 0.4, 0.38))
        _window_lines(ins, prop.t, [(prop.vhat, PROPOSED), (ref.vhat, REFERENCE)], (0.0, hi), held=True)
        if t_bar is not None:
            ins.axvline(t_bar, color="k", ls=":", lw=0.8)
        ins.set_title(r"the $v_a$ phase: $\dot v_a = \Gamma|\sigma|$ until $\bar t$, then (24)", fontsize=6, pad=2)
        ins.tick_params(labelsize=6)
        ins.set_xlabel("t (s)", fontsize=6, labelpad=1)
        ins.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    _legend(fig, list(axes), ncol=3)
    _finish(fig, "Figure 5. Barrier function and adaptive law against |w(t)| (4.2 and 4.3 (b))", legend_rows=2)
    return fig


def fig06_control(data: FigureData) -> Any:
    prop, ref = data.pairs["nominal"]
    fig = plt.figure(figsize=(9, 5))
    gs = fig.add_gridspec(2, 2, width_ratios=(3, 1))
    full = [fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[1, 0])]
    zoom = [fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[1, 1])]
    full[1].sharex(full[0])
    full[1].sharey(full[0])
    for ax, z, res, style, name in (
        (full[0], zoom[0], prop, PROPOSED, "proposed"),
        (full[1], zoom[1], ref, REFERENCE, "reference [1]"),
    ):
        _line(ax, res.t, res.u[:, 0], style)
        ax.set_ylabel(f"$u(t)$, {name}", fontsize=8)
        ax.set_xlim(res.t[0], res.t[-1])
        t_mid = res.t[int(len(res.t) * 0.375)]
        _window_lines(z, res.t, [(res.u[:, 0], style)], (t_mid, t_mid + CHATTER_ZOOM), held=True)
        z.set_title(f"sample by sample (held: stairs), {t_mid:.4g}–{t_mid + CHATTER_ZOOM:.4g} s", fontsize=7, pad=2)
    full[1].set_xlabel("t (s)")
    zoom[1].set_xlabel("t (s)")
    _legend(fig, full)
    _finish(fig, "Figure 6. Control inputs (4.2)")
    return fig


def _two_scenarios(  # noqa: PLR0913  rows, height, panel drawer, data, the plt.subplots options
    rows: int,
    height: float,
    draw: Callable[[Sequence[Any], tuple[Any, Any], np.ndarray, bool], None],
    data: FigureData,
    *,
    title: str,
    height_ratios: Sequence[float] | None = None,
    sharex: bool = True,
) -> Any:
    fig, axes = plt.subplots(rows, 2, figsize=(11, height), sharex=sharex, squeeze=False, height_ratios=height_ratios)
    for col, (scen, tag) in enumerate((("noise", "(a)"), ("abrupt", "(b)"))):
        pair = data.pairs[scen]
        draw(list(axes[:, col]), pair, data.disturbance[scen], col == 1)
        axes[0, col].set_title(f"{tag} {_scenario_title(pair[0])}", fontsize=9)
    _legend(fig, list(axes.ravel()))
    _finish(fig, title)
    return fig


def fig07_states_43(data: FigureData) -> Any:
    def draw(axes: Sequence[Any], pair: tuple[Any, Any], w: np.ndarray, shade: bool) -> None:
        _states(axes[:3], *pair)
        _disturbance(axes[3], pair[0], w)
        axes[3].set_xlabel("t (s)")
        axes[0].set_xlim(pair[0].t[0], pair[0].t[-1])
        if shade:
            for ax in axes:
                _shade(ax, data)

    return _two_scenarios(
        4,
        7.5,
        draw,
        data,
        height_ratios=(1, 1, 1, 0.6),
        title="Figure 7. State trajectories (a) with noise (b) with an abrupt change of the disturbance",
    )


def _surface_43(kind: str, title: str, data: FigureData) -> Any:
    def draw(axes: Sequence[Any], pair: tuple[Any, Any], w: np.ndarray, shade: bool) -> None:
        _surface(axes, *pair, data, kind=kind, shade=shade)

    return _two_scenarios(3, 8.0, draw, data, title=title, sharex=False)


def fig08_surface_s_43(data: FigureData) -> Any:
    return _surface_43(
        "s",
        "Figure 8. Nonlinear sliding surface (a) with noise (b) with an abrupt change; s and ζ "
        "as the controller computes them from the measurement",
        data,
    )


def fig09_surface_sigma_43(data: FigureData) -> Any:
    return _surface_43(
        "sigma", "Figure 9. Nonsingular terminal sliding surface (a) with noise (b) with an abrupt change", data
    )


def fig10_control_43(data: FigureData) -> Any:
    def draw(axes: Sequence[Any], pair: tuple[Any, Any], w: np.ndarray, shade: bool) -> None:
        prop, ref = pair
        for ax, res, style, name in ((axes[0], prop, PROPOSED, "proposed"), (axes[1], ref, REFERENCE, "[1]")):
            _line(ax, res.t, res.u[:, 0], style)
            ax.set_ylabel(f"$u(t)$, {name}", fontsize=8)
            ax.set_xlim(res.t[0], res.t[-1])
        axes[1].set_ylim(axes[0].get_ylim())
        _mark_spike(axes[0], prop, data.epsilon)
        _u_zoom(axes[2], prop, ref)
        _disturbance(axes[3], prop, w)
        axes[3].set_xlim(prop.t[0], prop.t[-1])
        axes[3].set_xlabel("t (s)")
        if shade:
            for ax in (axes[0], axes[1], axes[3]):
                _shade(ax, data)

    return _two_scenarios(
        4,
        8.5,
        draw,
        data,
        sharex=False,
        height_ratios=(1, 1, 0.8, 0.6),
        title="Figure 10. Control inputs (a) with noise (b) with an abrupt change",
    )


#: file stem -> the function that draws it
FIGURES: dict[str, Callable[[FigureData], Any]] = {
    "fig02_states": fig02_states,
    "fig03_surface_s": fig03_surface_s,
    "fig04_surface_sigma": fig04_surface_sigma,
    "fig05_gains": fig05_gains,
    "fig06_control": fig06_control,
    "fig07_states_43": fig07_states_43,
    "fig08_surface_s_43": fig08_surface_s_43,
    "fig09_surface_sigma_43": fig09_surface_sigma_43,
    "fig10_control_43": fig10_control_43,
}


def write_figure(stem: str, out: Path, data: FigureData) -> list[Path]:
    """Draw figure ``stem`` from ``data`` and write ``out/stem.png`` and ``out/stem.pdf``."""
    fig = FIGURES[stem](data)
    try:
        paths = [out / f"{stem}.png", out / f"{stem}.pdf"]
        fig.savefig(paths[0], dpi=DPI)
        fig.savefig(paths[1], dpi=DPI)
    finally:
        plt.close(fig)
    return paths
