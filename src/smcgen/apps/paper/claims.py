"""``results.md`` of ``smcgen paper``: the claims of section 4 against the measured numbers.

Every number in the text comes from a run (the ``lookup`` callable returns
the metrics of :func:`smcgen.metrics.run_metrics` for a scenario, a law and
parameter overrides); every verdict and every "helps / hurts / no measurable
effect" is computed from those numbers, so the text stays true when a number
changes.  Nothing here simulates.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from smcgen.metrics import DEFINITIONS, RESIDUAL_WINDOW, SETTLING_FRACTION

#: "omega = 0" of the ablation: the spec's rules require omega > 0 (CONTRACT.md section 1), so the terminal
#: term is switched off by a value at which omega I and omega sig(s)^(a/b) are below 1e-9 of s
OMEGA_OFF = 1e-9

__all__ = ["TOLERANCE", "Context", "results_markdown"]

Lookup = Callable[..., dict[str, Any]]  # lookup(scenario, law, **overrides) -> metrics
#: relative change below which an ablation has "no measurable effect"
TOLERANCE = 0.01


@dataclass(frozen=True)
class Context:
    """The numbers of the design and the plan that the text needs (from the artifacts)."""

    epsilon: float
    omega: float
    mu: float
    dt: float
    t_final: float
    steps: int
    exponent: tuple[int, int]
    F: np.ndarray
    gamma: np.ndarray
    P: np.ndarray
    A12: np.ndarray
    noise_std: float
    noise_power: float
    true_bound: dict[str, float]
    low_gain: float
    deltas: tuple[float, ...]
    window: tuple[float, float]
    source: str
    backend: str


def _f(v: Any, fmt: str = ".3g") -> str:
    return "—" if v is None else format(float(v), fmt)


def _t(v: Any) -> str:
    return "never" if v is None else f"{float(v):.3g} s"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def _lt(a: Any, b: Any) -> bool:
    """a < b with None (never / not settled) as +infinity."""
    return (math.inf if a is None else a) < (math.inf if b is None else b)


def _verdict(ok: bool, partly: bool = False) -> str:
    return "**holds**" if ok else ("**partly**" if partly else "**does not hold**")


def _rel(new: Any, base: Any) -> float | None:
    if new is None or base is None or base == 0:
        return None
    return (new - base) / abs(base)


def _effect(new: Any, base: Any, what: str) -> str:
    """Plain words for an ablation: ``new`` without the contribution, ``base`` with it (an error measure)."""
    d = _rel(new, base)
    if d is None:
        return f"{what} {_f(new)} without it vs {_f(base)} with it"
    if abs(d) < TOLERANCE:
        return f"{what} changes by {d:+.1%} without it (no measurable effect)"
    return f"{what} is {d:+.1%} without it ({'it helps' if d > 0 else 'it hurts'})"


def _claims(m: Lookup, c: Context) -> list[tuple[str, str, str, str]]:
    scen = ("nominal", "noise", "abrupt", "noise_abrupt")
    P = {s: m(s, "adaptive") for s in scen}
    R = {s: m(s, "reference") for s in scen}
    a, b = c.exponent
    nom = P["nominal"]
    band = nom["settling_band"]
    lim = (c.mu + nom["max_vhat"]) * c.dt / 2
    ts = nom["s0"] ** (1 - a / b) / (c.omega * (1 - a / b))
    s_noise = c.noise_std * math.sqrt(float(np.sum(c.F**2)) + 1.0)
    dmax = max(c.deltas)
    sat = m("nominal", "adaptive", switching="sat", boundary_layer=dmax)

    def vs(key: str, s: str) -> str:
        return f"{_f(P[s][key])} vs {_f(R[s][key])}"

    rows = []
    x1_ok = all(_lt(x["residual_x1"], band) for x in (nom, R["nominal"]))
    z_band = nom["residual_x2"] > band
    rows.append(
        (
            "Fig. 2",
            "4.2: the states converge to zero",
            f"residual |x1| (last {RESIDUAL_WINDOW:g} s): proposed {_f(nom['residual_x1'])}, reference "
            f"{_f(R['nominal']['residual_x1'])} (settling band {_f(band)}); residual |x2| (the jerk state z) "
            f"{_f(nom['residual_x2'])} vs {_f(R['nominal']['residual_x2'])}, of the order of the sampling "
            f"oscillation (μ + v̂) dt/2 = {_f(lim)}",
            _verdict(x1_ok) + (" for x1; z oscillates in a band, it does not converge to zero" if z_band else ""),
        )
    )
    f1 = _lt(nom["settling_time"], R["nominal"]["settling_time"])
    f2 = nom["iae"] < R["nominal"]["iae"]
    rows.append(
        (
            "Fig. 2",
            "4.2: the proposed method is faster and more accurate than [1]",
            f"settling time of x1 ({SETTLING_FRACTION:.0%} band): {_t(nom['settling_time'])} vs "
            f"{_t(R['nominal']['settling_time'])}; IAE {vs('iae', 'nominal')}; residual |x1| "
            f"{vs('residual_x1', 'nominal')}",
            _verdict(f1 and f2, f1 or f2),
        )
    )
    s_zero = nom["residual_s"] < 1e-3
    rows.append(
        (
            "Fig. 3",
            "4.2: the nonlinear surface s converges to zero in finite time",
            f"|s| stays in a band of {_f(nom['residual_s'])} (last {RESIDUAL_WINDOW:g} s); on σ = 0, "
            f"s' = −ω s^(a/b) with a/b = {a}/{b} > 1 converges only asymptotically, and (20) gives "
            f"t_s − t_0 = s(0)^(1−a/b)/(ω(1−a/b)) = {ts:.3g} s for s(0) = {nom['s0']:.4g}"
            + (" (negative: (20) is not a reaching time for a/b > 1)" if ts < 0 else ""),
            _verdict(s_zero and a < b),
        )
    )
    rows.append(
        (
            "Fig. 4",
            "4.2: the proposed σ converges faster than σ_r of [1]",
            f"reach time (|σ| ≤ ε = {c.epsilon:g}): {_t(nom['reach_time'])} vs {_t(R['nominal']['reach_time'])}, "
            f"from |σ(0)| = {_f(nom['sigma0'])} vs |σ_r(0)| = {_f(R['nominal']['sigma0'])}",
            _verdict(_lt(nom["reach_time"], R["nominal"]["reach_time"])),
        )
    )
    inside = {s: _lt(P[s]["max_abs_sigma_after_switch"], c.epsilon) and P[s]["guard_events"] == 0 for s in scen}
    held = [s for s in scen if inside[s]]
    rows.append(
        (
            "Thm. 3–4",
            "after t̄ the barrier keeps |σ| < ε: the guard never engages",
            "; ".join(
                f"{s}: max |σ| after t̄ {_f(P[s]['max_abs_sigma_after_switch'])}, guard episodes "
                f"{P[s]['guard_episodes']}"
                for s in scen
            )
            + f". The measured σ carries the noise through s = C1 y1 + y2: std ≈ {c.noise_std:.3g}·sqrt(|F|² + 1) "
            f"= {s_noise:.3g}" + (" > ε" if s_noise > c.epsilon else ""),
            _verdict(len(held) == len(scen), bool(held)) + (f" (holds in: {', '.join(held)})" if held else ""),
        )
    )
    low = {s: m(s, "adaptive", **{"mu": c.low_gain, "reference.eta": c.low_gain}) for s in ("nominal", "abrupt")}
    ratio = P["abrupt"]["vhat_peak_in_window"] / P["nominal"]["vhat_peak_in_window"]
    ratio_low = low["abrupt"]["vhat_peak_in_window"] / low["nominal"]["vhat_peak_in_window"]
    rows.append(
        (
            "Fig. 5",
            "4.2: the barrier function is not sensitive to the disturbance, unlike the adaptive law of [1]",
            f"peak v̂ over {c.window[0]:g}–{c.window[1]:g} s, w = {c.true_bound['nominal']:g} sin vs "
            f"{c.true_bound['abrupt']:g} sin: {_f(P['nominal']['vhat_peak_in_window'])} vs "
            f"{_f(P['abrupt']['vhat_peak_in_window'])} ({ratio:.3g}×) at μ = {c.mu:g}, "
            f"{_f(low['nominal']['vhat_peak_in_window'])} vs {_f(low['abrupt']['vhat_peak_in_window'])} "
            f"({ratio_low:.3g}×) at μ = {c.low_gain:g}: v_psb = |σ|/(ε − |σ|) follows |σ|, which follows |w|. "
            f"The gain k of [1] at {c.t_final:g} s: {_f(R['nominal']['final_vhat'])} (nominal), "
            f"{_f(R['abrupt']['final_vhat'])} (abrupt); it never decreases",
            _verdict(ratio <= 1.5 and ratio_low <= 1.5, ratio <= 1.5)
            + (f" (only at μ = {c.mu:g}, where μ ≫ |w| keeps |σ| small)" if ratio <= 1.5 < ratio_low else ""),
        )
    )
    keys = ("peak_abs_u", "control_energy", "control_total_variation")
    u_better = [nom[k] < R["nominal"][k] for k in keys]
    rows.append(
        (
            "Fig. 6",
            "4.2: better transient and steady-state control input than [1]",
            f"peak |u| {vs('peak_abs_u', 'nominal')}; ∫u² dt {vs('control_energy', 'nominal')}; "
            f"TV(u) {vs('control_total_variation', 'nominal')}",
            _verdict(all(u_better), any(u_better)),
        )
    )
    chat = nom["u_sign_change_fraction"]
    rows.append(
        (
            "Fig. 6",
            "4.2: there is no chattering in the proposed control input",
            f"u changes sign at {chat:.1%} of the samples, TV(u) = {_f(nom['control_total_variation'])} over "
            f"{c.t_final:g} s with peak |u| {_f(nom['peak_abs_u'])}; with sat, δ = {dmax:g}: "
            f"{sat['u_sign_change_fraction']:.2%} sign changes, TV(u) = {_f(sat['control_total_variation'])}, "
            f"residual |x1| {_f(sat['residual_x1'])} (sign: {_f(nom['residual_x1'])})",
            _verdict(chat < 0.01),
        )
    )
    for s, fig in (("noise", "Fig. 7 (a)"), ("abrupt", "Fig. 7 (b)")):
        g = [P[s]["iae"] < R[s]["iae"], _lt(P[s]["residual_x1"], R[s]["residual_x1"])]
        if P[s]["settling_time"] is not None or R[s]["settling_time"] is not None:  # else neither settles
            g.append(_lt(P[s]["settling_time"], R[s]["settling_time"]))
        rows.append(
            (
                fig,
                f"4.3: the states are stabilized faster and better than with [1] ({s})",
                f"settling {_t(P[s]['settling_time'])} vs {_t(R[s]['settling_time'])}; IAE {vs('iae', s)}; "
                f"residual |x1| {vs('residual_x1', s)}; peak |x1| over {c.window[0]:g}–{c.window[1]:g} s "
                f"{vs('x1_peak_in_window', s)}",
                _verdict(all(g), any(g)),
            )
        )
    rows.append(
        (
            "Fig. 8",
            "4.3: s converges to the origin in finite time under noise and the abrupt change",
            f"residual |s| (last {RESIDUAL_WINDOW:g} s): noise {_f(P['noise']['residual_s'])}, abrupt "
            f"{_f(P['abrupt']['residual_s'])} (nominal {_f(nom['residual_s'])})",
            _verdict(max(P["noise"]["residual_s"], P["abrupt"]["residual_s"]) < 1e-3),
        )
    )
    sig_ok = {s: P[s]["residual_sigma"] < c.epsilon for s in ("noise", "abrupt")}
    rows.append(
        (
            "Fig. 9",
            "4.3: σ converges under noise and the abrupt change, better than σ_r of [1]",
            f"residual |σ| vs |σ_r| (last {RESIDUAL_WINDOW:g} s): noise {vs('residual_sigma', 'noise')}, abrupt "
            f"{vs('residual_sigma', 'abrupt')}; within ε = {c.epsilon:g}: "
            + ", ".join(f"{s} {'yes' if ok else 'no'}" for s, ok in sig_ok.items()),
            _verdict(
                all(sig_ok.values()) and all(P[s]["residual_sigma"] < R[s]["residual_sigma"] for s in sig_ok),
                any(sig_ok.values()),
            ),
        )
    )
    return rows


def _kind(new: Any, base: Any) -> str:
    d = _rel(new, base)
    if d is None or abs(d) < TOLERANCE:
        return "none"
    return "helps" if d > 0 else "hurts"


def _summary(m: Lookup, c: Context) -> str:
    """One line per contribution: what removing it does to the IAE, at both gain levels."""
    variants = (
        ("(i)/(iii) φ (γ = 0 removes it)", {"gamma": [0.0] * c.gamma.size}),
        ("(ii) the terminal surface (12) (ω → 0 removes it)", {"omega": OMEGA_OFF}),
        ("(iv) the barrier phase (switch_fraction = 0 removes it)", {"switch_fraction": 0.0}),
    )
    lines = [
        "",
        f"In short (IAE of the states, nominal and abrupt; 'no measurable effect' is a change below {TOLERANCE:.0%}):",
        "",
    ]
    for name, ov in variants:
        parts = []
        for mu, g in ((c.mu, {}), (c.low_gain, {"mu": c.low_gain, "reference.eta": c.low_gain})):
            eff = []
            for s in ("nominal", "abrupt"):
                new, base = m(s, "adaptive", **ov, **g)["iae"], m(s, "adaptive", **g)["iae"]
                k = _kind(new, base)
                d = _rel(new, base)
                eff.append(f"{s}: {'no measurable effect' if k == 'none' else k} ({d:+.1%} without it)")
            parts.append(f"at μ = {mu:g} " + ", ".join(eff))
        lines.append(f"- {name}: " + "; ".join(parts) + ".")
    return "\n".join(lines) + "\n"


def _contributions(m: Lookup, c: Context) -> str:
    r = c.F.shape[1]
    phi_share = float(np.max(c.gamma) * np.linalg.norm(c.A12.T @ c.P) / np.linalg.norm(c.F))
    out = [_summary(m, c)]
    for low in (False, True):
        g = {"mu": c.low_gain, "reference.eta": c.low_gain} if low else {}
        mu = c.low_gain if low else c.mu
        base = {s: m(s, "adaptive", **g) for s in ("nominal", "abrupt")}
        no_phi = {s: m(s, "adaptive", gamma=[0.0] * (c.gamma.size), **g) for s in base}
        no_w = {s: m(s, "adaptive", omega=OMEGA_OFF, **g) for s in base}
        no_b = {s: m(s, "adaptive", switch_fraction=0.0, **g) for s in base}
        fx = m("abrupt", "fixed", v=c.true_bound["abrupt"], **g)
        fw = m("abrupt", "fixed", v=c.true_bound["nominal"], **g)
        ref = m("abrupt", "reference", **g)
        out.append(f"\n**μ = η = {mu:g}{' (the paper)' if not low else ''}.**\n")

        def eff(ablated: dict, s: str, key: str, label: str, base: dict = base) -> str:
            return _effect(ablated[s][key], base[s][key], label)

        out.append(
            f"- (i)/(iii) φ: {eff(no_phi, 'nominal', 'iae', 'IAE (nominal)')}; "
            f"{eff(no_phi, 'abrupt', 'iae', 'IAE (abrupt)')}; settling "
            f"{_t(no_phi['nominal']['settling_time'])} without it vs {_t(base['nominal']['settling_time'])}."
        )
        d_ii = _rel(no_w["nominal"]["iae"], base["nominal"]["iae"])
        why = ""
        if d_ii is not None and d_ii < -TOLERANCE:
            why = (
                f" Why: the integral of (12) leaves s = −ω I ≠ 0 when σ reaches zero, and on σ = 0 s decays only "
                f"as s' = −ω s^(a/b), slowly (residual |s| {_f(base['nominal']['residual_s'])} with it, "
                f"{_f(no_w['nominal']['residual_s'])} without it)."
            )
        out.append(
            f"- (ii) the terminal surface (12): {eff(no_w, 'nominal', 'iae', 'IAE (nominal)')}; "
            f"{eff(no_w, 'abrupt', 'iae', 'IAE (abrupt)')}; residual |x1| "
            f"{_f(no_w['nominal']['residual_x1'])} without it vs {_f(base['nominal']['residual_x1'])}.{why}"
        )
        out.append(
            f"- (iv) the barrier phase: {eff(no_b, 'abrupt', 'iae', 'IAE (abrupt)')}; "
            f"{eff(no_b, 'abrupt', 'x1_peak_in_window', 'peak |x1| during the abrupt change')}; "
            f"{eff(no_b, 'nominal', 'control_total_variation', 'TV(u) (nominal)')}; "
            f"the adaptive gain (23) alone ends at v_a = {_f(no_b['abrupt']['final_vhat'])} (it only grows)."
        )
        out.append(
            f"- against a fixed gain (13) in the abrupt scenario: peak |x1| during the change "
            f"{_f(base['abrupt']['x1_peak_in_window'])} (proposed), {_f(fx['x1_peak_in_window'])} (fixed, true "
            f"bound {c.true_bound['abrupt']:g}), {_f(fw['x1_peak_in_window'])} (fixed, bound of 4.2, "
            f"{c.true_bound['nominal']:g}), {_f(ref['x1_peak_in_window'])} (reference); IAE "
            f"{_f(base['abrupt']['iae'])}, {_f(fx['iae'])}, {_f(fw['iae'])}, {_f(ref['iae'])}; TV(u) "
            f"{_f(base['abrupt']['control_total_variation'])}, {_f(fx['control_total_variation'])}, "
            f"{_f(fw['control_total_variation'])}, {_f(ref['control_total_variation'])}."
        )
    out.append(
        f"\nφ shifts C1 = F − φ A12ᵀP by at most γ |A12ᵀP| / |F| = {phi_share:.2%} of F with these numbers "
        f"(F = {c.F.tolist()}, γ = {c.gamma.tolist()}, r = {r})."
    )
    sign = m("nominal", "adaptive")  # the paper's switching function
    lim = (c.mu + sign["max_vhat"]) * c.dt / 2
    parts = []
    for d in c.deltas:
        for name in ("sat", "tanh"):
            x = m("nominal", "adaptive", switching=name, boundary_layer=d)
            parts.append(
                f"{name} δ = {d:g}: TV(u) {_f(x['control_total_variation'])}, residual |x1| {_f(x['residual_x1'])}"
            )
    out.append(
        f"\n**Switching function** (paper gains, nominal; sign: TV(u) {_f(sign['control_total_variation'])}, "
        f"residual |x1| {_f(sign['residual_x1'])}): " + "; ".join(parts) + ". The sampled loop chatters "
        f"whatever the function while δ < (μ + v̂) dt/2 = {lim:.3g}; above it the boundary layer removes the "
        "chattering and, here, also improves accuracy, because the sign law's error is its own sampling "
        "oscillation."
    )
    return "\n".join(out) + "\n"


def results_markdown(m: Lookup, c: Context) -> str:
    """The whole ``results.md``."""
    rows = _claims(m, c)
    table = [
        "| figure | claim | measured (proposed vs reference where two numbers) | verdict |",
        "| --- | --- | --- | --- |",
    ]
    table += ["| " + " | ".join(_cell(x) for x in row) + " |" for row in rows]
    n_hold = sum("**holds**" in r[3] for r in rows)
    return "\n".join(
        [
            "# Results: where the paper's section 4 holds and where not",
            "",
            "Written by `smcgen paper` from its own runs; `docs/results.md` is a copy of `OUT/results.md` "
            "(`smcgen paper -o /tmp/paper_out && cp /tmp/paper_out/results.md docs/results.md`). "
            f"Artifacts: {c.source}; backend {c.backend}. Every run: dt = {c.dt:g} s, t_final = {c.t_final:g} s "
            f"({c.steps} samples), sampled-data controller with zero-order hold, RK4 plant step (CONTRACT.md "
            "section 3). Proposed = law `adaptive` (21)-(24) with the gains of 4.2; reference = the reconstruction "
            "of [1] (docs/reference_method.md) with the same sample time, p/q, η = μ, k(0) = v_a(0) and rate = Γ. "
            f"The fixed law (13) gets the true bound of each run ({c.true_bound['nominal']:g}, or "
            f"{c.true_bound['abrupt']:g} with the abrupt change). Noise of 4.3 (a): Simulink's band-limited white "
            f"noise, variance power / sample_time, i.e. std {c.noise_std:.3g} on every measured state (read as the "
            f"variance itself, power would give std {math.sqrt(c.noise_power):.3g}; that reading is not run here).",
            "",
            f"## The paper's claims ({n_hold} of {len(rows)} hold as stated)",
            "",
            "\n".join(table),
            "",
            "## What each contribution (i)-(iv) changes in the numbers",
            "",
            "(i) the nonlinear surface (4) and (iii) the function φ in it are one knob here: with γ = 0 the surface "
            "is the linear F x1 + x2 (ablation γ = 0). (ii) is the nonsingular terminal surface (12): ω = 0 gives "
            "σ = s. (iv) is the barrier-function phase (22)-(24): switch_fraction = 0 keeps the adaptive gain (23) "
            f"for ever. At the paper's μ = {c.mu:g} the switching gain is "
            f"{c.mu / c.true_bound['abrupt']:.3g} times the largest disturbance, so "
            f"the gain adaptation has little to do; the second block repeats the ablation at μ = η = {c.low_gain:g}, "
            f"below the amplitude {c.true_bound['abrupt']:g} of the abrupt disturbance. An error measure that is "
            "larger without a contribution means the contribution helps.",
            _contributions(m, c),
            "## Definitions",
            "",
            DEFINITIONS,
            "",
            "The full tables are `metrics.md` and `ablation.md` beside this file (CSV: `metrics.csv`, `ablation.csv`).",
            "",
        ]
    )
