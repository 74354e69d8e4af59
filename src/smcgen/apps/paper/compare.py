"""The sections of ``results.md`` that compare: the paper against ours, side by side; the baselines at
their chosen gains and at matched control effort; the notes on the figures.

Every number is computed here from the design (the artifacts' parameters) or read from the runs'
metrics through the ``lookup`` of :mod:`.claims`; nothing here simulates.  :func:`fair_runs` lists the
runs the fair comparison reads, so that the runner can run them first.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .claims import CLAIMS, EFFORT_NAMES, TOLERANCE, Context, Lookup, Study, matched_bandwidth
from .data import PAPER_P
from .study import Match, Run, make_run

__all__ = ["FAIR_SCENARIOS", "baselines", "fair_comparison", "fair_runs", "figure_notes", "side_by_side"]

#: the scenarios of the fair comparison
FAIR_SCENARIOS = ("nominal", "abrupt", "noise")
GAIN_NAMES = {"reference.eta": "η", "super_twisting.k1": "k1", "super_twisting.k2": "k2"}


def _f(v: Any, fmt: str = ".3g") -> str:
    return "—" if v is None else format(float(v), fmt)


def _t(v: Any) -> str:
    return "never" if v is None else f"{float(v):.4g} s"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _lower(a: Any, b: Any) -> bool:
    return a is not None and b is not None and float(a) < float(b) - TOLERANCE * abs(float(b))


def _mat(M: np.ndarray, fmt: str = ".4g") -> str:
    return "[" + ", ".join("[" + ", ".join(format(float(v), fmt) for v in row) + "]" for row in np.atleast_2d(M)) + "]"


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    out += ["| " + " | ".join(_cell(x) for x in r) + " |" for r in rows]
    return "\n".join(out) + "\n"


# -- the paper against ours ----------------------------------------------------------------------------------


def _s0(c: Context, P: np.ndarray) -> float:
    """s(0) = C1 x1(0) + x2(0) with C1 = F - phi(x1(0)) A12^T P (x1_ref = x1(0), so phi = -gamma/e)."""
    r = c.F.shape[1]
    x0 = np.asarray(c.x0, float)
    x1, x2 = x0[:r], x0[r:]
    ref = np.asarray(c.controller.get("x1_ref", x1), float)
    phi = -c.gamma * math.exp(-float(x1 @ x1) / float(ref @ ref))
    C1 = c.F - np.diag(phi) @ c.A12.T @ P
    return float(np.linalg.norm(C1 @ x1 + x2))


def side_by_side(m: Lookup, c: Context) -> str:
    """Every number section 4 prints or implies, against what the spec uses and the runs measure."""
    ctl = c.controller
    a, b = c.exponent
    Acl = c.A11 - c.A12 @ c.F
    Pp = np.asarray(PAPER_P, float)
    Qp = -(Acl.T @ Pp + Pp @ Acl)
    Qp_eig = np.linalg.eigvalsh(Qp)
    rho = float(np.min(np.linalg.eigvalsh(c.Q)) / np.max(np.linalg.eigvalsh(c.P)))
    rho_p = float(1.0 / np.max(np.linalg.eigvalsh(Pp)))
    p, r = m("nominal", "adaptive"), m("nominal", "reference")
    ab, nz = m("abrupt", "adaptive"), m("noise", "adaptive")
    s0, s0p = _s0(c, c.P), _s0(c, Pp)
    bound, bound_p = float(p["sigma0"]) / c.mu, s0p / c.mu
    ts = float(p["s0"]) ** (1 - a / b) / (c.omega * (1 - a / b))
    pl = c.plant_parameters
    ref = ctl.get("reference", {})
    nstd = c.noise_std
    s_noise = nstd * math.sqrt(float(np.sum(c.F**2)) + 1.0)
    ratio = float(ab["vhat_peak_in_window"]) / float(p["vhat_peak_in_window"])
    rows = [
        (
            "a, b in (34)",
            "a = 5, b = 3 (listed among the control parameters of 4.2)",
            f"a = {pl['a']:g}, b = {pl['b']:g}",
            "the same letters are the exponent of (12); both readings are used (docs/spec.md)",
        ),
        ("exponent a/b of (12)", "odd a, b with 1 < a/b < 2; 4.2 lists a = 5, b = 3", f"{a}/{b}", ""),
        ("c in (34)", "not printed", f"{pl['c']:g}", "condition `plant.c` in the claims table: c from −0.2 to 0.2"),
        (
            "γ, ω, ε, μ",
            "0.1, 0.1, 0.3, 150",
            f"{float(c.gamma[0]):g}, {c.omega:g}, {c.epsilon:g}, {c.mu:g}",
            "as printed",
        ),
        ("Γ of (23)", "'ℑ = 0.3' (a symbol used nowhere else)", f"{float(ctl['Gamma']):g}", "read as Γ"),
        ("F", "[5 5]", _mat(c.F, "g"), "as printed"),
        ("Q of (3)", "not printed", _mat(c.Q, "g"), ""),
        (
            "P of (3)",
            _mat(Pp, "g"),
            _mat(c.P),
            f"the printed P solves (3) for Q = {_mat(Qp)} (eigenvalues {', '.join(f'{e:.3g}' for e in Qp_eig)}: "
            "not positive definite); it solves the transposed equation (docs/paper_audit.md, item P)",
        ),
        (
            "ρ = λmin(Q)/λmax(P) of (11)",
            f"not printed; {rho_p:.4g} with the printed P and Q = I",
            f"{rho:.4g}",
            "the rate of V1 on s = 0 (Theorem 1)",
        ),
        (
            "x1(0), x2(0), v_a(0)",
            "[0.4, 0.2], 0.2, 0.2",
            f"{list(c.x0[: c.F.shape[1]])}, {c.x0[c.F.shape[1]]:g}, {float(ctl['va0']):g}",
            "as printed",
        ),
        (
            "w(t)",
            "0.2 sin(1.5πt); 7.5 sin(1.5πt) on (5, 10) s in 4.3",
            f"max |w| on the grid {c.true_bound['nominal']:g}, {c.true_bound['abrupt']:g}",
            "checked on every run's grid",
        ),
        (
            "v of (13), (16)",
            "|w| ≤ v, not printed",
            f"{float(ctl['v']):g} (law fixed only)",
            f"the abrupt change breaks |w| ≤ v ({c.true_bound['abrupt']:g} > {float(ctl['v']):g})",
        ),
        (
            "noise of 4.3",
            f"'power {c.noise_power:g}, sample time {c.noise_sample_time:g}'",
            f"std {nstd:g} on every state (also run: std {math.sqrt(c.noise_power):g})",
            f"std of s from the noise alone ≈ {nstd:g}·sqrt(|F|² + 1) = {s_noise:.3g} vs ε = {c.epsilon:g}",
        ),
        (
            "sample time, solver",
            "not printed",
            f"dt = {c.dt * 1e3:g} ms, ZOH, RK4",
            "conditions `dt` (1, 0.1, 0.01 ms) and `plant_substeps` (K = 1, 10, 100 RK4 steps per sample)",
        ),
        (
            "t̄ of (22)",
            "'when the states reach the neighbourhood ε'",
            f"|σ| ≤ {float(ctl['switch_fraction']):g} ε; guard '{ctl.get('guard', 'readapt')}'",
            "conditions `switch_fraction`, `guard`",
        ),
        (
            "[1]'s gains",
            "not printed",
            f"G = {ref.get('G')}, β = {ref.get('beta')}, η = {ref.get('eta')}, "
            f"rate = {ref.get('rate')}, k0 = {ref.get('k0')}",
            "docs/reference_method.md; conditions `reference.*`",
        ),
        ("s(0) = σ(0)", f"implied: {s0p:.4g} (with the printed P)", f"{s0:.4g} (measured {_f(p['s0'], '.4g')})", ""),
        (
            "Theorem 2: reaching time of σ = 0",
            f"implied ≤ |σ(0)|/μ = {bound_p:.4g} s (not tabulated)",
            f"≤ {bound:.4g} s; measured {_t(p['sigma_zero_time'])} (interpolated; the sample "
            f"{_t(p['sigma_zero_sample'])}); abrupt {_t(ab['sigma_zero_time'])}",
            "claim `thm2_reaching_bound`",
        ),
        (
            "(20): t_s − t_0 on σ = 0",
            "'s converges to zero in finite time'",
            f"s(0)^(1−a/b)/(ω(1−a/b)) = {ts:.3g} s (negative: no finite time for a/b > 1); measured residual |s| "
            f"{_f(p['residual_s'])} at {c.t_final:g} s",
            "claims `fig3_s_finite_time`, `fig8*`",
        ),
        (
            "reach |σ| ≤ ε",
            "not printed ('fast convergence rate')",
            f"{_t(p['reach_time'])} (σ) vs {_t(r['reach_time'])} (σ_r of [1]); to 0: "
            f"{_t(p['sigma_zero_time'])} vs {_t(r['sigma_zero_time'])}",
            "claim `fig4_sigma_faster`",
        ),
        ("t̄ (switch to the barrier)", "not printed", f"{_t(p['switch_time'])}", ""),
        (
            "settling of x1 (2 % band)",
            "not printed ('fast')",
            f"{_t(p['settling_time'])} vs {_t(r['settling_time'])} ([1])",
            "claim `fig2_faster`",
        ),
        (
            "Theorems 3–4: |σ| after t̄",
            f"≤ ε = {c.epsilon:g}",
            f"max {_f(p['max_abs_sigma_after_switch'])} (nominal), {_f(ab['max_abs_sigma_after_switch'])} (abrupt), "
            f"{_f(nz['max_abs_sigma_after_switch'])} (noise, {nz['guard_episodes']} guard episodes)",
            "claims `thm34_*`",
        ),
        (
            "chattering",
            "'no chattering in the proposed control input'",
            f"u changes sign at {float(p['u_sign_change_fraction']):.1%} of the samples; residual |z| "
            f"{_f(p['residual_x2'])} ≈ (μ + v̂) dt/2 = {(c.mu + float(p['max_vhat'])) * c.dt / 2:.3g}",
            "claims `fig6_no_chattering`, `fig2_z_converges`",
        ),
        (
            "Fig. 5: v̂ and the disturbance",
            "'not sensitive to the external disturbance'",
            f"peak v̂ over 5–10 s {_f(p['vhat_peak_in_window'])} (nominal) vs {_f(ab['vhat_peak_in_window'])} "
            f"(abrupt): {ratio:.3g}×",
            "claim `fig5_insensitive`",
        ),
        (
            "Fig. 10: peak |u| with noise",
            "not discussed",
            f"{_f(nz['peak_abs_u'])} at t = {_f(nz['peak_u_time'], '.4g')} s (v̂ = {_f(nz['vhat_at_peak_u'])})",
            "the barrier's spikes: see the notes on the figures",
        ),
    ]
    return (
        "## The paper against ours, side by side\n\n"
        "Every number section 4 prints, or implies through the theorems it applies, against the number the "
        "spec uses or the runs measure (the paper's figures have no printed values: where it gives a time "
        "only as 'fast', the column says so).\n\n"
        + _table(("quantity", "the paper (printed, or implied)", "ours (used, or measured)", "note"), rows)
    )


# -- a fair comparison ---------------------------------------------------------------------------------------


def _st_gains(c: Context, lam: float) -> dict[str, Any]:
    st = c.controller["super_twisting"]
    return {"super_twisting.k1": float(st["k1"]) * math.sqrt(lam), "super_twisting.k2": float(st["k2"]) * lam}


def baselines(c: Context) -> dict[str, tuple[Any, tuple[float, float]]]:
    """law -> (gains(lambda), bracket of lambda) of the matched-effort bisection."""
    eta0 = float(c.controller.get("reference", {}).get("eta", c.mu))
    out: dict[str, tuple[Any, tuple[float, float]]] = {
        "reference": (lambda lam: {"reference.eta": eta0 * lam}, (0.25, 4.0)),
    }
    if "super_twisting" in c.controller:
        out["super_twisting"] = (lambda lam: _st_gains(c, lam), (0.1, 1e4))
    return out


def _rows(c: Context, matches: Sequence[Match]) -> list[tuple[str, str, str, dict[str, Any]]]:
    """(label, how the gains were chosen, law, overrides) of every law of the comparison."""
    ref = c.controller.get("reference", {})
    rows: list[tuple[str, str, str, dict[str, Any]]] = [
        ("proposed (21)-(24)", f"the paper's: μ = {c.mu:g}, Γ = {float(c.controller['Gamma']):g}", "adaptive", {}),
        (
            f"[1], η = {float(ref.get('eta', c.mu)):g}",
            "matched by construction: η = μ, rate = Γ, k0 = v_a(0), p/q = a/b, the same sample time and switching "
            "function; G, β free (docs/reference_method.md)",
            "reference",
            {},
        ),
    ]
    if "super_twisting" in c.controller:
        st = c.controller["super_twisting"]
        rows.append(
            (
                f"super-twisting, k1 = {float(st['k1']):g}, k2 = {float(st['k2']):g}",
                "Levant's rule: k2 > L = |dw/dt| ≤ 7.5·1.5π = 35.3 in 4.3 (b), k1 = 1.5 √k2, rounded up (docs/laws.md)",
                "super_twisting",
                {},
            )
        )
    Gb, pole_p, pole_r = matched_bandwidth(c)
    if Gb is not None and Gb != ref.get("G"):
        rows.append(
            (
                f"[1], G = {Gb}",
                f"matched bandwidth: [1]'s zero-dynamics pole −g1/g2 = {pole_r:.4g} placed at the slowest pole "
                f"{pole_p:.4g} of the proposed law's sliding dynamics (8) at x1 = 0 (the spec's G = {ref.get('G')} "
                f"puts it at {-float(ref['G'][0][0]) / float(ref['G'][0][1]):.4g})",
                "reference",
                {"reference.G": Gb},
            )
        )
    for mt in matches:
        what = EFFORT_NAMES.get(mt.measure, mt.measure)
        name = "[1]" if mt.law == "reference" else "super-twisting"
        if not mt.ok:
            continue
        gains = ", ".join(f"{GAIN_NAMES.get(k, k)} = {v:.4g}" for k, v in mt.overrides.items())
        rows.append(
            (
                f"{name}, {gains}",
                f"matched {what} (nominal): gains scaled ×{mt.scale:.4g} by bisection, {what} "
                f"{_f(mt.achieved, '.4g')} vs the proposed law's {_f(mt.target, '.4g')}",
                mt.law,
                dict(mt.overrides),
            )
        )
    return rows


def fair_runs(c: Context, matches: Sequence[Match]) -> list[Run]:
    """The runs :func:`fair_comparison` reads."""
    return [make_run(s, law, **ov) for _l, _h, law, ov in _rows(c, matches) for s in FAIR_SCENARIOS]


def _peak_event(m: Lookup) -> str:
    """The event that sets the proposed law's peak |u| (nominal), in words."""
    p = m("nominal", "adaptive")
    tp, sw = p.get("peak_u_time"), p.get("switch_time")
    if tp is None:
        return ""
    where = "in the v_a phase (23)" if sw is None or tp < sw else "in the barrier phase (24)"
    return (
        f"The proposed law's peak |u| = {_f(p['peak_abs_u'])} is at t = {float(tp):.4g} s, {where} (t̄ = {_t(sw)}, "
        f"v̂ = {_f(p.get('vhat_at_peak_u'))} there): the gain switch, not the initial error, sets it."
        if sw is not None and tp >= sw and tp - sw <= 2 * float(p["dt"])
        else f"The proposed law's peak |u| = {_f(p['peak_abs_u'])} is at t = {float(tp):.4g} s, {where}."
    )


def _fig2_under(m: Lookup, c: Context, law: str, ov: dict[str, Any]) -> str:
    """The verdicts of the Fig. 2 claims with this baseline in the place of [1]."""

    def look(scenario: str, name: str, **over: Any) -> dict[str, Any]:
        if name == "reference" and not over:
            return m(scenario, law, **ov)
        return m(scenario, name, **over)

    out = []
    for claim in CLAIMS:
        if claim.id in ("fig2_faster", "fig2_more_accurate"):
            ok, _ev = claim.test(look, c)
            out.append(f"{claim.id.removeprefix('fig2_')}: {'holds' if ok else 'fails'}")
    return ", ".join(out)


def fair_comparison(m: Lookup, c: Context, matches: Sequence[Match]) -> str:
    """The baselines at their chosen gains, at matched closed-loop bandwidth and at the proposed law's
    control effort (energy, peak |u|, total variation) and accuracy; the Fig. 2 verdicts under each."""
    rows: list[tuple[str, ...]] = []
    verdicts = []
    prop = [m(s, "adaptive") for s in FAIR_SCENARIOS]
    for label, how, law, ov in _rows(c, matches):
        n, a, z = (m(s, law, **ov) for s in FAIR_SCENARIOS)
        if law != "adaptive":
            parts = []
            for s, p, b in zip(FAIR_SCENARIOS, prop, (n, a, z), strict=True):
                word = "lower" if _lower(p["iae"], b["iae"]) else "higher" if _lower(b["iae"], p["iae"]) else "the same"
                parts.append(f"{s} {word} ({_f(p['iae'])} vs {_f(b['iae'])})")
            verdicts.append(f"- against {label}: the proposed law's IAE is " + ", ".join(parts) + ".")
        rows.append(
            (
                label,
                how,
                _f(n["iae"]),
                _f(n["residual_x1"]),
                _t(n["settling_time"]),
                f"{_f(n['peak_abs_u'])} at {_t(n.get('peak_u_time'))}",
                _f(n["control_energy"]),
                _f(n["control_total_variation"]),
                _f(a["iae"]),
                _f(a["x1_peak_in_window"]),
                _f(z["iae"]),
                _f(z["residual_x1"]),
                "—" if law == "adaptive" else _fig2_under(m, c, law, ov),
            )
        )
    head = (
        "law, gains",
        "how the gains were chosen",
        "IAE",
        "residual abs x1",
        "settle x1",
        "peak abs u",
        "∫u² dt",
        "TV(u)",
        "abrupt: IAE",
        "abrupt: peak abs x1, 5–10 s",
        "noise: IAE",
        "noise: residual abs x1",
        "Fig. 2 claims with it as [1]",
    )
    unreached = [
        f"{'[1]' if mt.law == 'reference' else 'super-twisting'} cannot match the proposed law's "
        f"{EFFORT_NAMES.get(mt.measure, mt.measure)} ({_f(mt.target, '.4g')}) with its gains scaled "
        f"in ×[{mt.bracket[0]:g}, {mt.bracket[1]:g}]: it spends {_f(mt.reach[0], '.4g')} to {_f(mt.reach[1], '.4g')}"
        for mt in matches
        if not mt.ok
    ]
    p = m("nominal", "adaptive")
    lim = (c.mu + float(p["max_vhat"])) * c.dt
    text = [
        "## A fair comparison: how the baselines' gains were chosen, and at matched control effort\n",
        "The paper compares with [1] at gains it does not print. Our [1] is matched to the proposed law by "
        "construction (the same switching margin η = μ, adaptation rate, initial gain, exponent, sample time and "
        "switching function), which leaves its control effort to chance; the comparison a reviewer trusts is the "
        "one at the same effort. So each baseline's gains are scaled by one factor λ ([1]: η → λη; super-twisting: "
        "k1 → √λ k1, k2 → λ k2, which keeps Levant's ratio k1/√k2) and λ is bisected until one measure of the "
        "baseline equals the proposed law's in the nominal scenario: its control energy ∫u² dt, its peak |u|, its "
        "total variation TV(u), or its accuracy (IAE); each measure is one row (`--set` with the printed gains "
        "reproduces it). The event that sets each is in the table: the peak |u| column gives its time, and the "
        "energy and TV(u) of a sign law are set by its sampling chattering, not by its transient (below). "
        f"{_peak_event(m)} [1] is also run at matched closed-loop "
        "bandwidth: its surface ζ = G x1 has the one zero-dynamics pole −g1/g2, placed at the slowest pole of the "
        "proposed law's sliding dynamics (8). The last column gives the verdicts of the Fig. 2 claims `fig2_faster` "
        "and `fig2_more_accurate` with that row's law in the place of [1]. Columns without a prefix are the nominal "
        "scenario (4.2).\n",
        _table(head, rows),
    ]
    text.append("\n" + "\n".join(verdicts) + "\n")
    if unreached:
        text.append("; ".join(unreached) + ".")
    text.append(
        f"\nThe proposed law's energy is almost all chattering: u switches by about 2(μ + v̂) every sample, so "
        f"∫u² dt ≈ (μ + v̂)² t_final = {(c.mu + float(p['max_vhat'])) ** 2 * c.t_final:.3g}, whatever the state "
        f"does (its quasi-sliding step is (μ + v̂) dt = {lim:.3g}). A continuous law such as super-twisting spends "
        "that much only if its gains are raised until it chatters too; matched on peak |u| it reaches the same "
        "transient authority with a smooth input.\n"
    )
    return "\n".join(text) + "\n"


# -- notes on the figures ---------------------------------------------------------------------------------------


def figure_notes(m: Lookup, c: Context, study: Study) -> str:
    """What the figures show that the paper does not discuss: Figure 10's spikes; how the figures are laid out."""
    nz = m("noise", "adaptive")
    eps = c.epsilon
    sig = float(nz["sigma_at_peak_u"])
    seeds = []
    for cond in study.conditions:
        if cond.choice in ("noise.seed", "noise") and not cond.spec:
            x = m("noise", "adaptive", **dict(cond.overrides))
            seeds.append(f"{cond.label}: {_f(x['peak_abs_u'])} (v̂ = {_f(x['vhat_at_peak_u'])})")
    return (
        "## Notes on the figures\n\n"
        f"**Figure 10 (a): the spikes of u under noise.** The proposed law's peak |u| with the noise of 4.3 is "
        f"{_f(nz['peak_abs_u'])} at t = {_f(nz['peak_u_time'], '.4g')} s, in the barrier phase, where the measured "
        f"|σ| = {sig:.5g} lies {eps - sig:.2g} below ε = {eps:g}: the barrier gain (24), v_psb = |σ|/(ε − |σ|), is "
        f"{_f(nz['vhat_at_peak_u'])} there and u = −(v̂ + μ) sgn σ + (the model terms). The noise puts σ near ε "
        f"many times (the guard engages in {nz['guard_episodes']} episodes, where |σ| ≥ ε), and each sample that "
        "lands just below ε gives a spike whose height is 1/(ε − |σ|): random, and not bounded by the design. With "
        "other draws and the other noise reading the peak is " + "; ".join(seeds) + ". The paper neither shows "
        "nor discusses these spikes; its Theorem 4 assumes |σ| < ε, which the noise breaks.\n\n"
        "**How the figures are drawn.** No inset covers data: the zooms are panels of their own (the reaching "
        "phase 0–0.1 s; the quasi-sliding band of s and σ with the y-axis scaled to it, ±ε drawn in Figures 4 and "
        "9; u sample by sample over 20 ms in Figures 6 and 10, drawn as stairs because u is held over each "
        "sample), except the inset of the v_a phase in Figure 5 (v̂ as stairs too), which sits in an empty part of "
        "the axes (the y-axis is extended above the data for it). A full-horizon trace that oscillates within a "
        "pixel column (the sampling chattering, the noise) is drawn as its envelope, the band from its minimum to "
        "its maximum over each of 1500 bins, lightly filled, with its mean over 400 bins as the line (the "
        "reaching phase sample by sample), so that no panel is a wall of colour; a smooth trace is drawn through "
        "every extreme. [1] is the thin line drawn on top of the wide proposed one, so that both show where they "
        "coincide. Every panel has its time axis labelled. Figure 5 draws v̂ and [1]'s k against |w(t)|, in 4.2 "
        "and with the abrupt change: the claim `vhat_estimates_bound`. The 5–10 s window of the abrupt change is "
        "shaded in the (b) panels of Figures 7–10, the disturbance w(t) has its own panel in Figures 2, 7 and 10, "
        "and the largest spike of Figure 10 (a) is marked with its v̂ and |σ|. [1]'s surface is labelled ζ = G x1 "
        "(its analogue of s), never s.\n"
    )
