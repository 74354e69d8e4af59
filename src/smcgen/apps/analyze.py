"""``smcgen analyze``: what a control engineer looks at first (issue 22, item 5).

For one law and scenario, with the numbers of the gate (:meth:`smcgen.runtime.loader.Artifacts.resolve`):

1. **The sliding-mode poles**: on s = 0 the x1 dynamics are x1' = (A11 - A12 F) x1 ((1) with
   x2 = -F x1, the design of (3)); their eigenvalues, time constants and damping.
2. **The closed loop linearised at its operating point** (the origin, the law's initial controller
   state, t = 0) through python-control: :func:`smcgen.control.closed_loop_iosys` and
   ``linearize`` (finite differences of the discrete-time closed loop of CONTRACT.md section 3).
   The eigenvalues z of the sampled loop, their continuous equivalents ln(z) / dt, and the
   spectral radius.  sgn is discontinuous at s = 0, where a finite difference is no derivative:
   for ``switching = "sign"`` the loop is linearised with the implicit multiplier instead
   (CONTRACT.md 5.11: inside its layer |sigma| <= dt (vhat + mu) it is the linear map that the
   sampled sign realises on the surface), and the report says so.
3. **The Bode plot of the equivalent loop**: G(s) = (s I - (A11 - A12 F))^-1 A12, from the
   sliding variable s (as an input to (1) with x2 = s - F x1 on the linear part) to x1: how a residual
   s moves the states, the bandwidth of the design.

Writes ``OUT/analyze.json``, ``OUT/analyze.md`` and ``OUT/bode.png``.
"""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from smcgen import Artifacts, SmcgenWarning, atomic_write, json_safe

__all__ = ["MARGINAL", "analyze"]

#: |z| within this of 1 is a marginal mode (an integrator of the law: the adaptive gain, the mode flag)
MARGINAL = 1e-6


def _poles(eig: np.ndarray) -> list[dict[str, float]]:
    out = []
    for lam in sorted(eig, key=lambda z: (z.real, z.imag)):
        re, im = float(lam.real), float(lam.imag)
        wn = math.hypot(re, im)
        out.append(
            {
                "re": re,
                "im": im,
                "time_constant_s": (-1.0 / re) if re < 0 else math.inf,
                "natural_frequency_rad_s": wn,
                "damping": (-re / wn) if wn > 0 else 1.0,
            }
        )
    return out


def analyze(
    art: Artifacts,
    out_dir: str | Path,
    law: str | None = None,
    scenario: str | None = None,
    overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The analysis of the module docstring, written into ``out_dir``; the report as a dict."""
    import control as ct

    from smcgen import plant_units

    rv = art.resolve(law, scenario, overrides)
    sc = rv.scenario
    units = plant_units(art.manifest["spec"]["plant"]) or {}  # [plant] units, where the spec gives them
    names = list(art.manifest["states"])
    m, n = art.m, art.n
    r = n - m
    blocks = art.numpy_function("blocks")
    A11, A12, _ = blocks(np.asarray(sc.x0, float), rv.p)
    F = np.asarray(rv.values["F"], float).reshape(m, r)
    Acl = A11 - A12 @ F
    sliding = _poles(np.linalg.eigvals(Acl)) if r else []

    loop = _linearised_loop(art, rv, overrides)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    bode: dict[str, Any] = {}
    if r:
        G = ct.ss(Acl, A12, np.eye(r), np.zeros((r, m)))
        bode = _bode(G, names, units, out / "bode.png", art.name)
    report = {
        "name": art.name,
        "law": rv.law,
        "scenario": sc.name,
        "sliding_mode_poles": sliding,
        "A11_minus_A12_F": Acl.tolist(),
        "closed_loop_linearisation": loop,
        "equivalent_loop_bode": bode,
        "noise_left_out": sc.noise is not None,
        **({"units": units} if units else {}),
    }
    atomic_write(out / "analyze.json", json.dumps(json_safe(report), indent=1, allow_nan=False) + "\n")
    atomic_write(out / "analyze.md", _markdown(report))
    return report


def _linearised_loop(art: Artifacts, rv: Any, overrides: dict[str, Any] | None) -> dict[str, Any]:
    """Item 2 of the module docstring: the modes of the sampled closed loop linearised at its operating point."""
    from smcgen import closed_loop_iosys

    sc, n = rv.scenario, art.n
    ov = dict(overrides or {})
    note = ""
    if rv.controller.switching == "sign":
        ov["switching"] = "implicit"
        note = (
            "switching is sgn, discontinuous at s = 0: the loop is linearised with the implicit multiplier "
            "(CONTRACT.md 5.11), the linear map the sampled sign realises inside its layer dt (vhat + mu)"
        )
    dt = float(sc.dt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SmcgenWarning)  # a noise table is left out of the iosys (said below)
        sys, x0 = closed_loop_iosys(art, rv.law, sc.name, ov)
    xeq = np.array(x0, float)
    xeq[:n] = 0.0  # the origin of the plant, the law's initial controller state
    lin = sys.linearize(xeq, np.zeros(sys.ninputs), t=0.0)
    zs, vecs = np.linalg.eig(np.asarray(lin.A, float))
    labels = list(sys.state_labels)
    with np.errstate(divide="ignore", invalid="ignore"):
        cont = np.log(zs.astype(complex)) / dt
    modes = []
    for k, z in enumerate(zs):
        a = abs(z)
        kind = "stable" if a < 1 - MARGINAL else "marginal" if a <= 1 + MARGINAL else "unstable"
        c = cont[k]
        modes.append(
            {
                "z": {"re": float(z.real), "im": float(z.imag)},
                "abs": float(a),
                "continuous_equivalent": {"re": float(c.real), "im": float(c.imag)} if np.isfinite(c) else None,
                "kind": kind,
                "state": labels[int(np.argmax(np.abs(vecs[:, k])))],  # the state the mode lives in most
            }
        )
    marginal = [md for md in modes if md["kind"] == "marginal"]
    unstable = [md for md in modes if md["kind"] == "unstable"]
    return {
        "dt": dt,
        "states": labels,
        "modes": modes,
        "spectral_radius": float(np.max(np.abs(zs))) if zs.size else 0.0,
        "stable": not unstable,
        "marginal_states": [md["state"] for md in marginal],
        "note": note,
    }


def _bode(G: Any, names: list[str], units: dict[str, str], png: Path, title: str) -> dict[str, Any]:
    """Item 3 of the module docstring: the DC gains and bandwidths of G(s) (from the m sliding variables to the
    r states x1), its Bode plot into ``png``; ``names`` the states, ``units`` their [plant] units."""
    import control as ct

    r, m = int(G.noutputs), int(G.ninputs)
    # s_j has the unit of x2_j (s = C1 x1 + x2, (4)); G(s) maps s_j to x1_i
    s_units = [units.get(v) for v in names[r:]]

    w = np.logspace(-2, 4, 400)
    resp = ct.frequency_response(G, w)
    data = np.asarray(getattr(resp, "frdata", None) if hasattr(resp, "frdata") else resp.fresp)
    mag = np.abs(data)  # (outputs, inputs, freqs)
    dc = mag[:, :, 0]
    bw = []
    for i in range(r):
        for j in range(m):
            below = np.flatnonzero(mag[i, j] < dc[i, j] / math.sqrt(2))
            bw.append(float(w[below[0]]) if below.size and dc[i, j] > 0 else math.nan)
    bode: dict[str, Any] = {"dc_gain": dc.tolist(), "bandwidth_rad_s": bw}
    if units:  # the unit of each DC gain: x1_i per s_j
        bode["dc_gain_units"] = [
            [f"{units[names[i]]} per {s_units[j]}" if names[i] in units and s_units[j] else None for j in range(m)]
            for i in range(r)
        ]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 1, figsize=(7, 5.5), sharex=True)

    def with_unit(name: str, unit: str | None) -> str:
        return f"{name} [{unit}]" if unit else name

    for i in range(r):
        for j in range(m):
            lbl = f"{with_unit(f's{j + 1}', s_units[j])} -> {with_unit(names[i], units.get(names[i]))}"
            ax[0].semilogx(w, 20 * np.log10(np.maximum(mag[i, j], 1e-300)), label=lbl)
            ax[1].semilogx(w, np.degrees(np.unwrap(np.angle(data[i, j]))), label=lbl)
    ax[0].set_ylabel("|G| [dB]")
    ax[1].set_ylabel("phase [deg]")
    ax[1].set_xlabel("frequency [rad/s]")
    ax[0].set_title(f"{title}: the equivalent loop (sI - (A11 - A12 F))^-1 A12")
    ax[0].legend(fontsize=8)
    for a in ax:
        a.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return bode


def _verdict(loop: dict[str, Any]) -> str:
    """One phrase: stable, stable but for the law's integrators, or not stable."""
    if not loop["stable"]:
        return "NOT stable (a mode with |z| > 1)"
    if loop["marginal_states"]:
        return (
            f"stable but for marginal modes (|z| = 1) in {', '.join(loop['marginal_states'])} (the law's integrators)"
        )
    return "stable"


def _g(x: float) -> str:
    return f"{x:.4g}" if math.isfinite(x) else "inf"


def _markdown(rep: dict[str, Any]) -> str:
    lines = [
        f"# {rep['name']}: analysis of law {rep['law']}, scenario {rep['scenario']}",
        "",
        "## Sliding-mode poles: eig(A11 - A12 F)",
        "",
        "| pole | time constant [s] | natural frequency [rad/s] | damping |",
        "| --- | --- | --- | --- |",
    ]
    for p in rep["sliding_mode_poles"]:
        lines.append(
            f"| {_g(p['re'])} {'+' if p['im'] >= 0 else '-'} {_g(abs(p['im']))}j | {_g(p['time_constant_s'])} | "
            f"{_g(p['natural_frequency_rad_s'])} | {_g(p['damping'])} |"
        )
    loop = rep["closed_loop_linearisation"]

    def unit(state: str) -> str:
        u = (rep.get("units") or {}).get(state)
        return f" [{u}]" if u else ""

    lines += [
        "",
        f"## The sampled closed loop linearised at the origin (dt = {loop['dt']:g} s)",
        "",
        f"Spectral radius {_g(loop['spectral_radius'])}: {_verdict(loop)}.",
        *([f"Note: {loop['note']}."] if loop["note"] else []),
        "",
        "| z | \\|z\\| | ln(z) / dt | kind | mostly in |",
        "| --- | --- | --- | --- | --- |",
    ]
    for md in loop["modes"]:
        z, c = md["z"], md["continuous_equivalent"]
        ce = "-" if c is None else f"{_g(c['re'])} {'+' if c['im'] >= 0 else '-'} {_g(abs(c['im']))}j"
        lines.append(f"| {_g(z['re'])} {'+' if z['im'] >= 0 else '-'} {_g(abs(z['im']))}j | {_g(md['abs'])} | {ce} | "
                     f"{md['kind']} | {md['state']}{unit(md['state'])} |")  # fmt: skip
    bode = rep["equivalent_loop_bode"]
    if bode:
        lines += ["", "## The equivalent loop s -> x1 (bode.png)", "",
                  f"Bandwidth (-3 dB) [rad/s]: {', '.join(_g(b) for b in bode['bandwidth_rad_s'])}.", ""]  # fmt: skip
        if "dc_gain_units" in bode:
            gains = [
                f"{_g(g)}" + (f" {u}" if u else "")
                for row, urow in zip(bode["dc_gain"], bode["dc_gain_units"], strict=True)
                for g, u in zip(row, urow, strict=True)
            ]
            lines += [f"DC gain: {', '.join(gains)}.", ""]
    units = rep.get("units") or {}
    if units:
        lines += ["Units ([plant] units): " + ", ".join(f"{k} [{v}]" for k, v in units.items()) + ".", ""]
    return "\n".join(lines) + "\n"
