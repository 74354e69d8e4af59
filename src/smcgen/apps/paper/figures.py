"""Figures 2-10 of the paper's section 4: the proposed law against the reference method of [1].

matplotlib with the Agg backend; each figure is written as PNG and PDF, one file
per figure, the figure number in the name (``fig02_states.png`` ...
``fig10_control_43.png``).  The dense, chattering traces are rasterized in the
PDF so that the files stay small.  Every function takes
:class:`smcgen.simulator.SimulationResult` objects and writes files; nothing is
computed here that is not in the results.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt

__all__ = ["FIGURES", "minmax_decimate", "write_figure"]

PROPOSED = {"color": "C0", "lw": 0.9, "label": "proposed (21)-(24)"}
REFERENCE = {"color": "C3", "lw": 0.9, "alpha": 0.85, "label": "reference [1]"}
STATE_SYMBOLS = ("x", "y", "z")
DPI = 110
REACH_ZOOM = (0.0, 0.1)  # s, the reaching phase
CHATTER_ZOOM = 0.02  # s, width of the sample-by-sample zoom of u
BINS = 1500  # min/max bins of a full-horizon trace (more than the axes' width in pixels)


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


def _line(ax: Any, t: Any, y: Any, style: dict[str, Any], label: str | None = None) -> None:
    kw = dict(style)
    if label is not None:
        kw["label"] = label
    ax.plot(*minmax_decimate(np.asarray(t, float), np.asarray(y, float)), rasterized=True, **kw)


def _zoom(
    ax: Any,
    t: Any,
    series: Sequence[tuple[Any, dict[str, Any]]],
    window: tuple[float, float],
    *,
    where: Sequence[float] = (0.55, 0.5, 0.42, 0.42),
    marker: bool = False,
) -> None:
    """An inset axes showing ``series`` over ``window`` (seconds)."""
    ins = ax.inset_axes(list(where))
    lo, hi = window
    sel = (t >= lo) & (t <= hi)
    for y, style in series:
        kw = {k: v for k, v in style.items() if k != "label"}
        if marker:
            kw.update(marker=".", ms=2.5)
        ins.plot(t[sel], y[sel], **kw)
    ins.set_xlim(lo, hi)
    ins.tick_params(labelsize=6)
    ins.set_title(f"zoom {lo:g}–{hi:g} s", fontsize=6, pad=2)
    ins.grid(alpha=0.3)


def _legend_below(ax: Any, ncol: int = 3) -> None:
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.24), ncol=ncol, fontsize=7, frameon=False)


def _finish(fig: Any, axes: Sequence[Any], title: str) -> None:
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()


def _scenario_title(res: Any) -> str:
    return {
        "nominal": "4.2, nominal",
        "noise": "measurement noise (4.3)",
        "abrupt": "abrupt change of w for 5 < t < 10 s (4.3)",
        "noise_abrupt": "noise and abrupt change",
    }.get(res.scenario, res.scenario)


# -- panels: one axes, one scenario, proposed vs reference ---------------------------------------


def _states_panel(axes: Sequence[Any], prop: Any, ref: Any) -> None:
    for i, ax in enumerate(axes):
        sym = prop.states[i] if i < len(prop.states) else STATE_SYMBOLS[i]
        _line(ax, prop.t, prop.x[:, i], PROPOSED)
        _line(ax, ref.t, ref.x[:, i], REFERENCE)
        ax.set_ylabel(f"${sym}(t)$")


def _s_panel(ax: Any, prop: Any, ref: Any) -> None:
    _line(ax, prop.t, prop.s[:, 0], PROPOSED, "$s$ (4), proposed")
    _line(ax, ref.t, ref.s[:, 0], REFERENCE, r"$\zeta = Gx_1$, reference [1] (its analogue of $s$)")
    ax.set_ylabel(r"$s(t)$,  $\zeta(t)$")
    _zoom(ax, prop.t, [(prop.s[:, 0], PROPOSED), (ref.s[:, 0], REFERENCE)], REACH_ZOOM)


def _sigma_panel(ax: Any, prop: Any, ref: Any) -> None:
    _line(ax, prop.t, prop.sigma[:, 0], PROPOSED, r"$\sigma$ (12), proposed")
    _line(ax, ref.t, ref.sigma[:, 0], REFERENCE, r"$\sigma_r$, reference [1]")
    for sgn in (1, -1):
        ax.axhline(sgn * prop.epsilon, color="k", ls=":", lw=0.8, label=r"$\pm\varepsilon$ (24)" if sgn > 0 else None)
    ax.set_ylabel(r"$\sigma(t)$,  $\sigma_r(t)$")
    _zoom(ax, prop.t, [(prop.sigma[:, 0], PROPOSED), (ref.sigma[:, 0], REFERENCE)], REACH_ZOOM)


def _control_panel(axes: Sequence[Any], prop: Any, ref: Any) -> None:
    t_mid = prop.t[int(len(prop.t) * 0.375)]  # 7.5 s of 20: inside the abrupt change of 4.3
    window = (t_mid, t_mid + CHATTER_ZOOM)
    for ax, res, style, name in ((axes[0], prop, PROPOSED, "proposed"), (axes[1], ref, REFERENCE, "reference [1]")):
        _line(ax, res.t, res.u[:, 0], style, f"$u$, {name}")
        ax.set_ylabel("$u(t)$")
        ax.legend(loc="upper right", fontsize=7)
        _zoom(ax, res.t, [(res.u[:, 0], style)], window, where=(0.55, 0.08, 0.3, 0.38), marker=True)


# -- figures ---------------------------------------------------------------------------------


def fig02_states(prop: Any, ref: Any) -> Any:
    fig, axes = plt.subplots(3, 1, figsize=(7, 6), sharex=True)
    _states_panel(axes, prop, ref)
    axes[0].legend(loc="upper right", fontsize=7)
    _finish(fig, axes, "Figure 2. State trajectories (4.2)")
    return fig


def fig03_surface_s(prop: Any, ref: Any) -> Any:
    fig, ax = plt.subplots(figsize=(7, 3.8))
    _s_panel(ax, prop, ref)
    _legend_below(ax)
    _finish(fig, [ax], "Figure 3. Nonlinear sliding surface (4.2)")
    return fig


def fig04_surface_sigma(prop: Any, ref: Any) -> Any:
    fig, ax = plt.subplots(figsize=(7, 3.8))
    _sigma_panel(ax, prop, ref)
    _legend_below(ax)
    _finish(fig, [ax], "Figure 4. Nonsingular terminal sliding surface (4.2)")
    return fig


def fig05_gains(prop: Any, ref: Any) -> Any:
    fig, ax = plt.subplots(figsize=(7, 3.8))
    _line(ax, prop.t, prop.vhat, PROPOSED, r"$\hat v$ (22): $v_a$ (23) until $\bar t$, then $v_{psb}$ (24)")
    _line(ax, ref.t, ref.vhat, REFERENCE, r"$k$, adaptive gain of [1] ($\dot k = \mathrm{rate}\,|\sigma_r|$)")
    sw = prop.t[prop.switched > 0.5]
    if sw.size:
        ax.axvline(sw[0], color="k", ls=":", lw=0.8, label=rf"$\bar t$ = {sw[0]:.3g} s")
    ax.set_ylabel(r"$\hat v(t)$,  $k(t)$")
    _legend_below(ax)
    _finish(fig, [ax], "Figure 5. Barrier function and adaptive law (4.2)")
    return fig


def fig06_control(prop: Any, ref: Any) -> Any:
    fig, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True, sharey=True)
    _control_panel(axes, prop, ref)
    _finish(fig, axes, "Figure 6. Control inputs (4.2); insets: sample by sample")
    return fig


def _two_scenarios(
    rows: int,
    height: float,
    draw: Callable[[Sequence[Any], Any, Any], None],
    a: tuple[Any, Any],
    b: tuple[Any, Any],
    *,
    title: str,
) -> Any:
    fig, axes = plt.subplots(rows, 2, figsize=(11, height), sharex=True, squeeze=False)
    for col, (pair, tag) in enumerate(((a, "(a)"), (b, "(b)"))):
        draw(list(axes[:, col]), *pair)
        axes[0, col].set_title(f"{tag} {_scenario_title(pair[0])}", fontsize=9)
    if rows == 1:
        for ax in axes[0, :]:
            _legend_below(ax, ncol=2)
    elif not axes[0, 0].get_legend():
        axes[0, 0].legend(loc="upper right", fontsize=7)
    for ax in axes[-1, :]:
        ax.set_xlabel("t (s)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def fig07_states_43(a: tuple[Any, Any], b: tuple[Any, Any]) -> Any:
    return _two_scenarios(
        3,
        6.5,
        _states_panel,
        a,
        b,
        title="Figure 7. State trajectories (a) with noise (b) with an abrupt change of the disturbance",
    )


def fig08_surface_s_43(a: tuple[Any, Any], b: tuple[Any, Any]) -> Any:
    return _two_scenarios(
        1,
        3.9,
        lambda axes, p, r: _s_panel(axes[0], p, r),
        a,
        b,
        title="Figure 8. Nonlinear sliding surface (a) with noise (b) with an abrupt change",
    )


def fig09_surface_sigma_43(a: tuple[Any, Any], b: tuple[Any, Any]) -> Any:
    return _two_scenarios(
        1,
        3.9,
        lambda axes, p, r: _sigma_panel(axes[0], p, r),
        a,
        b,
        title="Figure 9. Nonsingular terminal sliding surface (a) with noise (b) with an abrupt change",
    )


def fig10_control_43(a: tuple[Any, Any], b: tuple[Any, Any]) -> Any:
    return _two_scenarios(
        2,
        5.5,
        _control_panel,
        a,
        b,
        title="Figure 10. Control inputs (a) with noise (b) with an abrupt change; insets: sample by sample",
    )


#: file stem -> (function, which runs it takes: "42" one pair, "43" two pairs)
FIGURES: dict[str, tuple[Callable[..., Any], str]] = {
    "fig02_states": (fig02_states, "42"),
    "fig03_surface_s": (fig03_surface_s, "42"),
    "fig04_surface_sigma": (fig04_surface_sigma, "42"),
    "fig05_gains": (fig05_gains, "42"),
    "fig06_control": (fig06_control, "42"),
    "fig07_states_43": (fig07_states_43, "43"),
    "fig08_surface_s_43": (fig08_surface_s_43, "43"),
    "fig09_surface_sigma_43": (fig09_surface_sigma_43, "43"),
    "fig10_control_43": (fig10_control_43, "43"),
}


def write_figure(stem: str, out: Path, *args: Any) -> list[Path]:
    """Draw figure ``stem`` from ``args`` and write ``out/stem.png`` and ``out/stem.pdf``."""
    fn, _kind = FIGURES[stem]
    fig = fn(*args)
    try:
        paths = [out / f"{stem}.png", out / f"{stem}.pdf"]
        fig.savefig(paths[0], dpi=DPI)
        fig.savefig(paths[1], dpi=DPI)
    finally:
        plt.close(fig)
    return paths
