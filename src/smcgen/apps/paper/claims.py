"""The claims of section 4 with their conditions: ``claims.json`` and ``results.md`` of ``smcgen paper``.

Every claim the paper makes in section 4 is a :class:`Claim`: a statement and a test that decides, from the
metrics of a few runs, whether it holds ("holds" / "fails") and says why with the numbers (the evidence).
The test reads runs through a ``lookup(scenario, law, **overrides)`` callable only, so the same test is
evaluated

* under the spec's own choices (the baseline verdict), and
* under each :class:`Condition`, one at a time: a choice the paper leaves open (the sample time, the
  reconstruction of [1], the reading of the noise, the guard, switch_fraction, the plant parameter c, ...)
  set to another sensible value through the public override API.

A claim's verdict is its baseline verdict where every condition agrees, and "depends" where they disagree
(CONTRACT.md 5.6). Which conditions touch a claim is found, not declared: a condition is listed for a
claim when it changes at least one run the claim's test reads.  Nothing here simulates: the runner runs
what :func:`claim_runs` asks for and passes the metrics in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from smcgen import METRIC_DEFINITIONS as DEFINITIONS
from smcgen import RESIDUAL_WINDOW, SETTLING_FRACTION

from .study import Match, Run, freeze, make_run, thaw

#: "omega = 0" of the ablation: the spec's rules require omega > 0 (CONTRACT.md section 1), so the terminal
#: term is switched off by a value at which omega I and omega sig(s)^(a/b) are below 1e-9 of s
OMEGA_OFF = 1e-9

__all__ = [
    "CLAIMS",
    "CRITERIA",
    "EFFORT_NAMES",
    "OMEGA_OFF",
    "TOLERANCE",
    "VERDICTS",
    "Claim",
    "Condition",
    "Context",
    "Criterion",
    "NotEvaluated",
    "Study",
    "claim_runs",
    "conditions",
    "criterion_conditions",
    "evaluate",
    "flip_value",
    "matched_bandwidth",
    "results_markdown",
]

Lookup = Callable[..., dict[str, Any]]  # lookup(scenario, law, **overrides) -> metrics
#: relative difference below which two numbers are "the same" (a comparison needs more than this to be won)
TOLERANCE = 0.01
#: the verdicts of claims.json
VERDICTS = ("holds", "fails", "depends")
#: "not sensitive" (Figure 5): the peak gain over the abrupt change grows by less than this factor
INSENSITIVE = 1.5


@dataclass(frozen=True)
class Context:
    """The numbers of the design and the plan that the text needs (from the artifacts and the design)."""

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
    A11: np.ndarray
    A12: np.ndarray
    Q: np.ndarray
    noise_std: float
    noise_power: float
    noise_sample_time: float
    noise_seed: int
    true_bound: dict[str, float]
    low_gain: float
    deltas: tuple[float, ...]
    window: tuple[float, float]
    source: str
    backend: str
    controller: dict[str, Any]  # the spec's [controller] table
    plant_parameters: dict[str, float]
    x0: tuple[float, ...]
    v_max: float  # the v_max of the guard "saturate" condition
    #: the cut-offs and metric choices of the verdicts (CRITERIA; absent: the spec's value)
    criteria: dict[str, Any] = field(default_factory=dict)


class NotEvaluated(Exception):
    """A run a claim needs under a condition was refused or failed: the condition is not evaluated."""


# -- formatting ---------------------------------------------------------------------------------------


def _f(v: Any, fmt: str = ".3g") -> str:
    return "—" if v is None else format(float(v), fmt)


def _t(v: Any) -> str:
    return "never" if v is None else f"{float(v):.4g} s"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _pc(v: Any) -> str:
    return "—" if v is None else f"{100 * float(v):.3g}%"


def _inf(v: Any) -> float:
    return math.inf if v is None else float(v)


def _lower(a: Any, b: Any, tol: float = TOLERANCE) -> bool:
    """a is lower than b by more than ``tol`` (relative; None is +infinity: never settled, never reached)."""
    fa, fb = _inf(a), _inf(b)
    if math.isinf(fa):
        return False
    if math.isinf(fb):
        return True
    return fa < fb - tol * abs(fb)


def _cmp(a: Any, b: Any, tol: float = TOLERANCE) -> str:
    """'<', '>' or '≈' (within ``tol``)."""
    if _lower(a, b, tol):
        return "<"
    if _lower(b, a, tol):
        return ">"
    return "≈"


# -- the cut-offs and metrics of the verdicts (item 2 of issue 26) ------------------------------------------


@dataclass(frozen=True)
class Criterion:
    """A cut-off or a choice of metric that a verdict rests on: itself a condition of the claim.

    Numeric cut-offs are tried at the ends of their ``sensible`` range, and the value at which the verdict
    flips is searched over ``search`` (geometric where ``log``) and written into the evidence; a metric choice
    is tried at each of its ``alternatives``.
    """

    name: str
    value: Any
    what: str  # what it is, for the labels and the variations table
    sensible: tuple[Any, ...]
    search: tuple[float, float] | None = None
    log: bool = False
    fmt: str = ".3g"

    def label(self, v: Any) -> str:
        return f"{self.what} = {v if isinstance(v, (str, list, tuple)) else format(float(v), self.fmt)}"


CRITERIA: dict[str, Criterion] = {
    c.name: c
    for c in (
        Criterion("margin", TOLERANCE, "tie margin of a comparison", (0.0, 0.05), (0.0, 1.0), fmt=".3g"),
        Criterion(
            "converge_fraction",
            SETTLING_FRACTION,
            "convergence band (share of the initial value)",
            (0.01, 0.05),
            (1e-6, 1.0),
            log=True,
        ),
        Criterion("insensitive", INSENSITIVE, "insensitivity ratio (peak gain growth)", (1.1, 3.0), (1.0, 1e3), True),
        Criterion(
            "chatter_fraction",
            0.01,
            "chattering cut-off (share of samples with a sign change of u)",
            (0.001, 0.1),
            (1e-6, 1.0),
            True,
        ),
        Criterion("cover", 0.95, "coverage cut-off (share of samples with v̂ ≥ |w|)", (0.9, 0.99), (0.0, 1.0)),
        Criterion("robust_ratio", 2.0, "robustness ratio (abrupt against nominal)", (1.5, 5.0), (1.0, 1e3), True),
        Criterion("rate_fraction", 1.0, "share of ρ the decay rate must reach", (0.5, 1.0), (1e-3, 1e3), True),
        Criterion("reach_lag", 1.0, "samples of lag allowed after |σ(0)|/μ", (0.0, 2.0), (0.0, 100.0), fmt=".3g"),
        Criterion("metric.fig2_fast", "settling_time", "metric of 'fast'", ("iae", "reach_time")),
        Criterion("metric.fig2_accurate", "residual_x1", "metric of 'accurate'", ("iae", "ise")),
        Criterion(
            "metric.fig4", "time_to_zero", "metric of 'fast convergence rate'", ("time_to_tenth", "time_to_epsilon")
        ),
        Criterion(
            "metric.fig6",
            "all",
            "metric of 'better input'",
            ("peak_abs_u", "control_energy", "control_total_variation"),
        ),
        Criterion("metric.fig7", "all", "metric of 'faster and better'", ("iae", "residual_x1", "settling_time")),
        # Q of (3) is not printed: the analytic claim of Theorem 1 is tried with other Q > 0 (P re-solved);
        # None is the spec's Q, the alternatives are made for the design's dimension by conditions()
        Criterion("Q", None, "Q of (3)", ()),
    )
}
METRIC_NAMES = {
    "settling_time": "settling time of x1",
    "iae": "IAE",
    "ise": "ISE",
    "reach_time": "time to |σ| ≤ ε",
    "residual_x1": "residual |x1|",
    "time_to_zero": "time for σ to reach 0",
    "time_to_epsilon": "time to |σ| ≤ ε",
    "time_to_tenth": "time for |σ| to fall to 0.1 of its own initial value",
    "peak_abs_u": "peak |u|",
    "control_energy": "∫u² dt",
    "control_total_variation": "TV(u)",
    "all": "all of them",
}


class _Seen(dict[str, Any]):
    """The criteria of a Context, remembering which ones a claim's test reads."""

    def __init__(self, base: dict[str, Any], seen: set[str]) -> None:
        super().__init__(base)
        self.seen = seen

    def get(self, key: str, default: Any = None) -> Any:
        self.seen.add(key)
        return super().get(key, default)


def _ch(c: Context, name: str) -> Any:
    """The value of criterion ``name`` under ``c`` (the spec's: CRITERIA[name].value)."""
    v = c.criteria.get(name, None)
    return CRITERIA[name].value if v is None else v


def _margin(c: Context) -> float:
    return float(_ch(c, "margin"))


# -- the claims ---------------------------------------------------------------------------------------------

Test = Callable[[Lookup, Context], tuple[bool, str]]


@dataclass(frozen=True)
class Claim:
    """One claim of the paper: where it is, what it says, how the verdict is decided, and the test."""

    id: str
    figure: str | None
    statement: str
    criterion: str
    test: Test = field(repr=False)


def _band_x2(p: dict[str, Any], c: Context) -> float:
    """The sampling oscillation of the jerk state, (mu + vhat) dt / 2 (half a switching step)."""
    return (c.mu + float(p["max_vhat"])) * float(p["dt"]) / 2


def _band(p: dict[str, Any], c: Context) -> float:
    """The convergence band: the criterion's share of |x1(0)| (settling_band is SETTLING_FRACTION |x1(0)|)."""
    return float(p["settling_band"]) / SETTLING_FRACTION * float(_ch(c, "converge_fraction"))


def _x1_converges(m: Lookup, c: Context) -> tuple[bool, str]:
    p = m("nominal", "adaptive")
    band = _band(p, c)
    ok = _inf(p["residual_x1"]) <= band
    return ok, (
        f"residual |x1| (last {RESIDUAL_WINDOW:g} s) {_f(p['residual_x1'])} {'≤' if ok else '>'} the "
        f"{float(_ch(c, 'converge_fraction')):.3g} |x1(0)| band {_f(band)}; x1 settles (2% band) at "
        f"{_t(p['settling_time'])}"
    )


def _z_converges(m: Lookup, c: Context) -> tuple[bool, str]:
    p = m("nominal", "adaptive")
    band = _band(p, c)
    ok = _inf(p["residual_x2"]) <= band
    return ok, (
        f"residual |z| (last {RESIDUAL_WINDOW:g} s) {_f(p['residual_x2'])} {'≤' if ok else '>'} the band "
        f"{_f(band)}: z keeps the sampling oscillation of the sign law, of the order of "
        f"(μ + v̂) dt/2 = {_f(_band_x2(p, c))} at dt = {float(p['dt']):g} s"
    )


def _faster(m: Lookup, c: Context) -> tuple[bool, str]:
    p, r = m("nominal", "adaptive"), m("nominal", "reference")
    key = str(_ch(c, "metric.fig2_fast"))
    ok = _lower(p[key], r[key], _margin(c))
    val = _t if key.endswith("time") else _f
    return ok, (
        f"{METRIC_NAMES[key]} {val(p[key])} (proposed) vs {val(r[key])} ([1]); x1 settles (2% band) at "
        f"{_t(p['settling_time'])} vs {_t(r['settling_time'])}, IAE {_f(p['iae'])} vs {_f(r['iae'])}"
    )


def _more_accurate(m: Lookup, c: Context) -> tuple[bool, str]:
    p, r = m("nominal", "adaptive"), m("nominal", "reference")
    key = str(_ch(c, "metric.fig2_accurate"))
    ok = _lower(p[key], r[key], _margin(c))
    return ok, (
        f"{METRIC_NAMES[key]} {_f(p[key])} (proposed) vs {_f(r[key])} ([1]); residual |x1| "
        f"{_f(p['residual_x1'])} vs {_f(r['residual_x1'])}, IAE {_f(p['iae'])} vs {_f(r['iae'])}"
    )


def _ts20(s0: float, c: Context) -> float:
    a, b = c.exponent
    return float(s0 ** (1 - a / b) / (c.omega * (1 - a / b)))


def _s_converges(scenario: str) -> Test:
    def test(m: Lookup, c: Context) -> tuple[bool, str]:
        p = m(scenario, "adaptive")
        frac = float(_ch(c, "converge_fraction"))
        ok = _inf(p["residual_s"]) <= frac * float(p["s0"])
        return ok, (
            f"residual |s| (last {RESIDUAL_WINDOW:g} s) {_f(p['residual_s'])} {'≤' if ok else '>'} "
            f"{frac:.3g} |s(0)| = {_f(frac * float(p['s0']))} (|s(0)| = {_f(p['s0'])}); the finite time of (20) is "
            "the analytic claim `eq20_finite_time`"
        )

    return test


def _eq20(m: Lookup, c: Context) -> tuple[bool, str]:
    p = m("nominal", "adaptive")
    a, b = c.exponent
    ts = _ts20(float(p["s0"]), c)
    return ts > 0, (
        f"(20) gives t_s − t_0 = s(0)^(1−a/b)/(ω(1−a/b)) = {ts:.3g} s with s(0) = {_f(p['s0'])}"
        + (
            f": negative for every s(0), because a/b = {a}/{b} > 1 makes 1 − a/b < 0; on σ = 0, s' = −ω s^(a/b) "
            "converges only as t^(−b/(a−b)) (docs/paper_audit.md, item eq20)"
            if ts <= 0
            else ""
        )
    )


def _sigma_faster(m: Lookup, c: Context) -> tuple[bool, str]:
    p, r = m("nominal", "adaptive"), m("nominal", "reference")
    key = str(_ch(c, "metric.fig4"))
    field_of = {"time_to_zero": "sigma_zero_time", "time_to_tenth": "sigma_tenth_time", "time_to_epsilon": "reach_time"}
    f = field_of[key]
    ok = _lower(p.get(f), r.get(f), _margin(c))
    return ok, (
        f"by the {METRIC_NAMES[key]}: {_t(p.get(f))} (proposed, σ from |σ(0)| = {_f(p['sigma0'])}) vs "
        f"{_t(r.get(f))} ([1], σ_r from |σ_r(0)| = {_f(r['sigma0'])}); to 0: {_t(p['sigma_zero_time'])} vs "
        f"{_t(r['sigma_zero_time'])}, to 0.1 of the initial value: {_t(p.get('sigma_tenth_time'))} vs "
        f"{_t(r.get('sigma_tenth_time'))}, to |σ| ≤ ε (the figure's level, a different distance for each surface): "
        f"{_t(p['reach_time'])} vs {_t(r['reach_time'])}"
    )


def _rho(c: Context, Q: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """ρ = λmin(Q)/λmax(P) of (11) and P of (3) for ``Q`` (default the spec's; P re-solved for another Q)."""
    if Q is None:
        Q, P = c.Q, c.P
    else:
        from smcgen import solve_3

        P = solve_3(c.A11 - c.A12 @ c.F, Q)  # the one solver of (3), as the design and the gate
    return float(np.min(np.linalg.eigvalsh(Q)) / np.max(np.linalg.eigvalsh(P))), P


def _thm1_analytic(m: Lookup, c: Context) -> tuple[bool, str]:
    q = _ch(c, "Q")
    Q = np.asarray(c.Q if q is None else q, float)
    rho, P = _rho(c, Q)
    p_pd = bool(np.min(np.linalg.eigvalsh(P)) > 0)
    worst = -math.inf
    for g in np.linspace(0.0, 1.0, 21):  # phi from 0 to -gamma: the range (6) takes
        phi = np.diag(-g * np.asarray(c.gamma, float).reshape(-1))
        Acl = c.A11 + c.A12 @ (phi @ c.A12.T @ P - c.F)
        M = Acl.T @ P + P @ Acl + rho * P
        worst = max(worst, float(np.max(np.linalg.eigvalsh((M + M.T) / 2))))
    scale = float(np.max(np.abs(np.linalg.eigvalsh(P)))) or 1.0
    ok = p_pd and rho > 0 and worst <= 1e-9 * scale
    return ok, (
        f"for φ from 0 to −γ, max eig((8)ᵀP + P(8) + ρP) = {worst:.3g} ≤ 0 (numerically: ≤ {1e-9 * scale:.2g}) with "
        f"ρ = λmin(Q)/λmax(P) = {rho:.4g}, P {'positive definite' if p_pd else 'NOT positive definite'} "
        f"(Q = {np.round(Q, 6).tolist()}): V1 ≤ V1(0) e^(−ρt) on s = 0"
    )


def _thm1_simulated(m: Lookup, c: Context) -> tuple[bool, str]:
    rho, _P = _rho(c)
    frac = float(_ch(c, "rate_fraction"))
    parts, ok = [], True
    for s in ("nominal", "abrupt"):
        p = m(s, "adaptive")
        rate = p.get("v1_rate")
        good = rate is not None and float(rate) >= frac * rho
        ok = ok and good
        parts.append(
            f"{s}: V1 = x1ᵀPx1 falls at the mean rate {_f(rate)} per s from t = {_t(p.get('v1_decay_from'))} (σ = 0) "
            f"to 1e-3 of its value there, {'≥' if good else '<'} {frac:.3g} ρ = {frac * rho:.4g}"
        )
    return ok, "; ".join(parts) + " (in the loop σ = 0, not s = 0: s = −ω∫s^(a/b) still drives x1)"


def _reaching_bound(m: Lookup, c: Context) -> tuple[bool, str]:
    parts, ok = [], True
    lag = float(_ch(c, "reach_lag"))
    for s in ("nominal", "abrupt"):
        p = m(s, "adaptive")
        bound = float(p["sigma0"]) / c.mu
        dt = float(p["dt"])
        t0 = p["sigma_zero_sample"]
        good = t0 is not None and t0 <= bound + lag * dt * (1 + 1e-9)
        ok = ok and good
        parts.append(
            f"{s}: σ reaches 0 at {_t(p['sigma_zero_time'])} (interpolated; the sample {_t(t0)}) against "
            f"|σ(0)|/μ = {_f(bound, '.4g')} s"
        )
    return ok, "; ".join(parts) + f" (the bound allows {lag:g} sample(s) of lag)"


def _reaches_epsilon(m: Lookup, c: Context) -> tuple[bool, str]:
    parts, ok = [], True
    for s in ("nominal", "noise", "abrupt", "noise_abrupt"):
        p = m(s, "adaptive")
        ok = ok and p["reach_time"] is not None
        parts.append(f"{s}: |σ| ≤ ε at {_t(p['reach_time'])}")
    return ok, "; ".join(parts)


def _barrier_holds(scenarios: tuple[str, ...]) -> Test:
    def test(m: Lookup, c: Context) -> tuple[bool, str]:
        parts, ok = [], True
        for s in scenarios:
            p = m(s, "adaptive")
            sw = p["switch_time"]
            inside = sw is not None and _inf(p["max_abs_sigma_after_switch"]) < c.epsilon
            good = inside and p["guard_events"] == 0
            ok = ok and good
            if sw is None:
                parts.append(f"{s}: the switch of (22) never fires (no barrier phase)")
            else:
                parts.append(
                    f"{s}: t̄ = {_t(sw)}, max |σ| after t̄ {_f(p['max_abs_sigma_after_switch'])} vs ε = "
                    f"{c.epsilon:g}, guard episodes {p['guard_episodes']} ({p['guard_events']} samples)"
                )
        return ok, "; ".join(parts)

    return test


def _estimates_bound(m: Lookup, c: Context) -> tuple[bool, str]:
    cut = float(_ch(c, "cover"))
    parts, ok = [], True
    for s in ("nominal", "abrupt"):
        p = m(s, "adaptive")
        cov, covw = p.get("vhat_cover_fraction"), p.get("vhat_cover_fraction_window")
        good = cov is not None and float(cov) >= cut
        ok = ok and good
        parts.append(
            f"{s}: v̂ ≥ |w(t)| at {_pc(cov)} of the samples after t̄ = {_t(p.get('estimate_from'))} "
            f"({'≥' if good else '<'} {_pc(cut)}), at {_pc(covw)} of those in {c.window[0]:g}–{c.window[1]:g} s, where "
            f"max |w| = {_f(p.get('w_peak_in_window'))}, peak v̂ {_f(p['vhat_peak_in_window'])}, mean v̂ "
            f"{_f(p.get('vhat_mean_over_w_window'))} max |w|"
        )
    return ok, "; ".join(parts)


def _robust(m: Lookup, c: Context) -> tuple[bool, str]:
    nom, ab = m("nominal", "adaptive"), m("abrupt", "adaptive")
    lim = float(_ch(c, "robust_ratio"))
    r_peak = _inf(ab["x1_peak_in_window"]) / float(nom["x1_peak_in_window"])
    r_res = _inf(ab["residual_x1"]) / float(nom["residual_x1"])
    ok = r_peak <= lim and r_res <= lim
    w = c.true_bound["abrupt"] / c.true_bound["nominal"]
    return ok, (
        f"with |w| {w:.3g}× larger over {c.window[0]:g}–{c.window[1]:g} s: peak |x1| there "
        f"{_f(ab['x1_peak_in_window'])} vs {_f(nom['x1_peak_in_window'])} without the change ({r_peak:.3g}×), "
        f"residual |x1| (last {RESIDUAL_WINDOW:g} s) {_f(ab['residual_x1'])} vs {_f(nom['residual_x1'])} "
        f"({r_res:.3g}×); both ≤ {lim:.3g}×: {'yes' if ok else 'no'}"
    )


def _ratio(p: dict[str, Any], n: dict[str, Any]) -> float:
    a, b = p["vhat_peak_in_window"], n["vhat_peak_in_window"]
    return math.inf if a is None or not b else float(a) / float(b)


def _insensitive(m: Lookup, c: Context) -> tuple[bool, str]:
    nom, ab = m("nominal", "adaptive"), m("abrupt", "adaptive")
    ratio = _ratio(ab, nom)
    w = c.true_bound["abrupt"] / c.true_bound["nominal"]
    lim = float(_ch(c, "insensitive"))
    ok = ratio <= lim
    return ok, (
        f"peak v̂ over {c.window[0]:g}–{c.window[1]:g} s: {_f(nom['vhat_peak_in_window'])} (w = "
        f"{c.true_bound['nominal']:g} sin) vs {_f(ab['vhat_peak_in_window'])} (w = {c.true_bound['abrupt']:g} sin): "
        f"{ratio:.3g}× for a {w:.3g}× disturbance ({'≤' if ok else '>'} {lim:.3g}×); v_psb = |σ|/(ε − |σ|) "
        "follows |σ|, which follows |w|"
    )


def _covers_better_than_1(m: Lookup, c: Context) -> tuple[bool, str]:
    p, r = m("abrupt", "adaptive"), m("abrupt", "reference")
    a, b = p.get("vhat_cover_fraction_window"), r.get("vhat_cover_fraction_window")
    ok = a is not None and b is not None and float(a) > float(b) + _margin(c) * abs(float(b))
    return ok, (
        f"share of the samples in {c.window[0]:g}–{c.window[1]:g} s where the gain covers |w(t)| (both gains "
        f"multiply sgn σ where w enters, so both are in the units of w): v̂ {_pc(a)} (proposed) vs k {_pc(b)} ([1]); "
        f"peak gain there {_f(p['vhat_peak_in_window'])} vs {_f(r['vhat_peak_in_window'])}, max |w| "
        f"{_f(p.get('w_peak_in_window'))}"
    )


def _better_input(m: Lookup, c: Context) -> tuple[bool, str]:
    p, r = m("nominal", "adaptive"), m("nominal", "reference")
    keys = (("peak_abs_u", "peak |u|"), ("control_energy", "∫u² dt"), ("control_total_variation", "TV(u)"))
    which = str(_ch(c, "metric.fig6"))
    tol = _margin(c)
    ok = all(_lower(p[k], r[k], tol) for k, _ in keys if which in ("all", k))
    ev = "; ".join(f"{lab} {_f(p[k])} {_cmp(p[k], r[k], tol)} {_f(r[k])}" for k, lab in keys)
    return ok, (
        f"{ev} (proposed vs [1]; peak |u| at t = {_f(p.get('peak_u_time'), '.4g')} s vs "
        f"{_f(r.get('peak_u_time'), '.4g')} s); judged by {METRIC_NAMES[which]}"
    )


def _no_chattering(m: Lookup, c: Context) -> tuple[bool, str]:
    p = m("nominal", "adaptive")
    frac = float(p["u_sign_change_fraction"])
    cut = float(_ch(c, "chatter_fraction"))
    ok = frac < cut
    return ok, (
        f"u changes sign at {frac:.3g} of the samples ({'<' if ok else '≥'} {cut:.3g}); TV(u) = "
        f"{_f(p['control_total_variation'])} over {c.t_final:g} s with peak |u| {_f(p['peak_abs_u'])}"
    )


def _states_better(scenario: str) -> Test:
    def test(m: Lookup, c: Context) -> tuple[bool, str]:
        p, r = m(scenario, "adaptive"), m(scenario, "reference")
        tol = _margin(c)
        which = str(_ch(c, "metric.fig7"))
        parts = [
            (
                "iae",
                _lower(p["iae"], r["iae"], tol),
                f"IAE {_f(p['iae'])} {_cmp(p['iae'], r['iae'], tol)} {_f(r['iae'])}",
            ),
            (
                "residual_x1",
                _lower(p["residual_x1"], r["residual_x1"], tol),
                f"residual |x1| {_f(p['residual_x1'])} {_cmp(p['residual_x1'], r['residual_x1'], tol)} "
                f"{_f(r['residual_x1'])}",
            ),
        ]
        if p["settling_time"] is not None or r["settling_time"] is not None:
            parts.append(
                (
                    "settling_time",
                    _lower(p["settling_time"], r["settling_time"], tol),
                    f"settling {_t(p['settling_time'])} vs {_t(r['settling_time'])}",
                )
            )
        used = [g for k, g, _ in parts if which in ("all", k)]
        ok = bool(used) and all(used)
        ev = "; ".join(t for _, _, t in parts) + f" (proposed vs [1]; judged by {METRIC_NAMES[which]})"
        if p["settling_time"] is None and r["settling_time"] is None:
            ev += f"; neither settles into the {SETTLING_FRACTION:.0%} band"
        return ok, ev

    return test


def _sigma_better(scenario: str) -> Test:
    def test(m: Lookup, c: Context) -> tuple[bool, str]:
        p, r = m(scenario, "adaptive"), m(scenario, "reference")
        inside = _inf(p["residual_sigma"]) < c.epsilon
        rel_p = _inf(p["residual_sigma"]) / float(p["sigma0"])
        rel_r = _inf(r["residual_sigma"]) / float(r["sigma0"])
        better = _lower(rel_p, rel_r, _margin(c))
        return inside and better, (
            f"residual |σ| (last {RESIDUAL_WINDOW:g} s) {_f(p['residual_sigma'])} "
            f"{'<' if inside else '≥'} ε = {c.epsilon:g}; relative to its own initial value {rel_p:.3g} "
            f"(|σ(0)| = {_f(p['sigma0'])}) vs [1]'s |σ_r| {rel_r:.3g} (|σ_r(0)| = {_f(r['sigma0'])}) "
            f"({'smaller' if better else 'not smaller'}; the two surfaces have different units, so only the ratios "
            "are compared)"
        )

    return test


def _barrier_improves(m: Lookup, c: Context) -> tuple[bool, str]:
    p, q = m("abrupt", "adaptive"), m("abrupt", "adaptive", switch_fraction=0.0)
    tol = _margin(c)
    ok = _lower(p["iae"], q["iae"], tol)
    return ok, (
        f"abrupt change: IAE {_f(p['iae'], '.4g')} with the barrier phase vs {_f(q['iae'], '.4g')} with the adaptive "
        f"gain (23) only (switch_fraction = 0), {_cmp(p['iae'], q['iae'], tol)}; peak |x1| in "
        f"{c.window[0]:g}–{c.window[1]:g} s {_f(p['x1_peak_in_window'])} vs {_f(q['x1_peak_in_window'])}"
    )


CLAIMS: tuple[Claim, ...] = (
    Claim(
        "vhat_estimates_bound",
        "Fig. 5",
        "Abstract, 3.3, conclusion: the barrier function adaptive technique estimates the unknown upper bound of "
        "the disturbance (the paper's central claim: v̂ against |w| over time)",
        "after t̄, v̂(t) ≥ |w(t)| at a share of the samples of at least the coverage cut-off, in 4.2 and in 4.3 (b)",
        _estimates_bound,
    ),
    Claim(
        "robust_to_disturbance_change",
        "Fig. 7 (b)",
        "4.3, conclusion: the controlled system is robust against variations of the external disturbance "
        "(absolute: the abrupt change against no change, not against [1])",
        "peak |x1| over the abrupt change's window and residual |x1| each at most the robustness ratio times "
        "their values without the change",
        _robust,
    ),
    Claim(
        "thm1_exponential_analytic",
        None,
        "Theorem 1 (10)-(11): on s = 0 the sliding dynamics (8) converge exponentially, V̇1 ≤ −ρ V1",
        "(8)ᵀP + P(8) + ρP ≤ 0 for every φ in [−γ, 0] and P > 0 (computed, no simulation)",
        _thm1_analytic,
    ),
    Claim(
        "thm1_exponential_simulated",
        None,
        "Theorem 1: the states converge exponentially at least at the rate ρ = λmin(Q)/λmax(P)",
        "mean decay rate of V1 = x1ᵀPx1 from σ = 0 until V1 is 1e-3 of its value there at least the cut-off "
        "times ρ (nominal and abrupt)",
        _thm1_simulated,
    ),
    Claim(
        "fig2_x1_converges",
        "Fig. 2",
        "4.2: the states converge to zero (x, y: the x1 part)",
        "residual |x1| over the last 5 s within the convergence band of |x1(0)|",
        _x1_converges,
    ),
    Claim(
        "fig2_z_converges",
        "Fig. 2",
        "4.2: the states converge to zero (z: the x2 part)",
        "residual |z| over the last 5 s within the convergence band of |x1(0)|",
        _z_converges,
    ),
    Claim(
        "fig2_faster",
        "Fig. 2",
        "4.2: the proposed method offers a fast response compared with the method of [1]",
        "the metric of 'fast' (settling time of x1, 2% band) lower than [1]'s by more than the tie margin",
        _faster,
    ),
    Claim(
        "fig2_more_accurate",
        "Fig. 2",
        "4.2: the proposed method offers an accurate response compared with the method of [1]",
        "the metric of 'accurate' (residual |x1|) lower than [1]'s by more than the tie margin",
        _more_accurate,
    ),
    Claim(
        "fig3_s_finite_time",
        "Fig. 3",
        "4.2: the nonlinear sliding surface s converges to zero (the simulated part of 'in finite time'; the "
        "analytic part is `eq20_finite_time`)",
        "residual |s| within the convergence band of |s(0)|",
        _s_converges("nominal"),
    ),
    Claim(
        "eq20_finite_time",
        "Fig. 3",
        "(17)-(20): on σ = 0, s reaches zero in the finite time t_s of (20) (the analytic part)",
        "(20) gives a positive t_s − t_0 for the run's s(0)",
        _eq20,
    ),
    Claim(
        "fig4_sigma_faster",
        "Fig. 4",
        "4.2: the proposed surface σ has a fast convergence rate with respect to σ_r of [1]",
        "the metric of 'fast convergence rate' (the time for σ to reach 0, each from its own initial value: the "
        "two surfaces are different functions of the same x(0), so the time to the level ε, which the figure "
        "shows, compares different distances) lower than [1]'s by more than the tie margin",
        _sigma_faster,
    ),
    Claim(
        "thm2_reaching_bound",
        None,
        "Theorem 2 (16): σ reaches 0 within |σ(0)|/μ",
        "the first sample with σ_k·σ_0 ≤ 0 at most the allowed lag (samples) after |σ(0)|/μ (noise-free scenarios)",
        _reaching_bound,
    ),
    Claim(
        "thm3_reaches_epsilon",
        None,
        "Theorem 3: with v̂ = v_a the states reach the neighbourhood |σ| ≤ ε of the manifold (12)",
        "|σ| ≤ ε at some sample, in each of the four scenarios",
        _reaches_epsilon,
    ),
    Claim(
        "thm34_barrier_holds",
        None,
        "Theorems 3–4: after t̄ the barrier function keeps |σ| < ε (the guard never engages), without noise",
        "the switch fires, max |σ| after t̄ < ε and no guard sample (nominal and abrupt)",
        _barrier_holds(("nominal", "abrupt")),
    ),
    Claim(
        "thm34_barrier_holds_noise",
        None,
        "Theorems 3–4: after t̄ the barrier function keeps |σ| < ε (the guard never engages), with the noise of 4.3",
        "the switch fires, max |σ| after t̄ < ε and no guard sample (noise and noise_abrupt)",
        _barrier_holds(("noise", "noise_abrupt")),
    ),
    Claim(
        "sec33_barrier_improves",
        None,
        "3.3: by employing the barrier-function adaptive TSMC approach the control performance is improved "
        "(against the adaptive gain (23) alone)",
        "IAE with the abrupt change lower with the barrier phase than with switch_fraction = 0 by more than the "
        "tie margin",
        _barrier_improves,
    ),
    Claim(
        "fig5_insensitive",
        "Fig. 5",
        "4.2: the barrier function is not sensitive to the external disturbance",
        "peak v̂ over the abrupt change's window grows by at most the insensitivity ratio when |w| grows 37.5×",
        _insensitive,
    ),
    Claim(
        "fig5_better_than_1",
        "Fig. 5",
        "4.2: the barrier function has more and accurate performance than the adaptive law of [1] (restated: [1]'s "
        "k is a monotone integrator, so 'less sensitive' cannot be won against it; both gains are compared "
        "against |w| instead)",
        "the share of the abrupt window's samples where the gain ≥ |w(t)| larger than for [1]'s k by more than "
        "the tie margin",
        _covers_better_than_1,
    ),
    Claim(
        "fig6_better_input",
        "Fig. 6",
        "4.2: better transient and steady-state control input than [1]",
        "the metric of 'better input' (peak |u|, ∫u² dt and TV(u) all) lower than [1]'s by more than the tie margin",
        _better_input,
    ),
    Claim(
        "fig6_no_chattering",
        "Fig. 6",
        "4.2: there is no chattering in the proposed control input",
        "u changes sign at fewer than the chattering cut-off of the samples",
        _no_chattering,
    ),
    Claim(
        "fig7a_states_noise",
        "Fig. 7 (a)",
        "4.3: the states are stabilized faster and better than with [1] (measurement noise)",
        "the metric of 'faster and better' (IAE, residual |x1| and, where either settles, the settling time: all) "
        "better by more than the tie margin",
        _states_better("noise"),
    ),
    Claim(
        "fig7b_states_abrupt",
        "Fig. 7 (b)",
        "4.3: the states are stabilized faster and better than with [1] (abrupt change of w)",
        "the metric of 'faster and better' (IAE, residual |x1| and, where either settles, the settling time: all) "
        "better by more than the tie margin",
        _states_better("abrupt"),
    ),
    Claim(
        "fig8a_s_noise",
        "Fig. 8 (a)",
        "4.3: s converges to the origin under measurement noise (the simulated part; the finite time is "
        "`eq20_finite_time`)",
        "residual |s| within the convergence band of |s(0)|",
        _s_converges("noise"),
    ),
    Claim(
        "fig8b_s_abrupt",
        "Fig. 8 (b)",
        "4.3: s converges to the origin under the abrupt change (the simulated part; the finite time is "
        "`eq20_finite_time`)",
        "residual |s| within the convergence band of |s(0)|",
        _s_converges("abrupt"),
    ),
    Claim(
        "fig9a_sigma_noise",
        "Fig. 9 (a)",
        "4.3: σ converges to the origin under measurement noise, compared with σ_r of [1]",
        "residual |σ| < ε, and residual over initial value smaller than [1]'s |σ_r| / |σ_r(0)| by more than the "
        "tie margin (like with like: σ and σ_r have different units)",
        _sigma_better("noise"),
    ),
    Claim(
        "fig9b_sigma_abrupt",
        "Fig. 9 (b)",
        "4.3: σ converges to the origin under the abrupt change, compared with σ_r of [1]",
        "residual |σ| < ε, and residual over initial value smaller than [1]'s |σ_r| / |σ_r(0)| by more than the "
        "tie margin (like with like: σ and σ_r have different units)",
        _sigma_better("abrupt"),
    ),
)


# -- the conditions -----------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Condition:
    """One choice the paper leaves open set to one value, applied to the runs it concerns; or (``criteria``)
    one cut-off or metric of the verdicts set to another value, which changes no run."""

    choice: str
    value: Any  # as written in claims.json
    label: str  # as written in results.md
    overrides: tuple[tuple[str, Any], ...]
    laws: tuple[str, ...] | None = None  # the laws it concerns (None: all)
    noisy: bool = False  # only the scenarios with measurement noise
    spec: bool = False  # the spec's own choice
    criteria: tuple[tuple[str, Any], ...] = ()  # (criterion, value): a condition of the verdict, not of a run

    def applies(self, run: Run) -> bool:
        if self.criteria:
            return False
        if self.laws is not None and run.law not in self.laws:
            return False
        return not self.noisy or run.scenario in NOISY

    def concerns(self, runs: Sequence[Run], read: set[str]) -> bool:
        """Whether the condition changes what a claim that reads ``runs`` and the criteria ``read`` sees."""
        if self.criteria:
            return any(k in read for k, _ in self.criteria)
        return any(self.applies(r) for r in runs)

    def apply(self, run: Run) -> Run:
        if self.spec or not self.applies(run):
            return run
        return run.with_overrides(dict(self.overrides))

    def context(self, c: Context) -> Context:
        """``c`` with this condition's criteria."""
        if not self.criteria or self.spec:
            return c
        return replace(c, criteria={**c.criteria, **{k: thaw(v) for k, v in self.criteria}})

    def lookup(self, base: Lookup) -> Lookup:
        """``base`` with this condition applied to every run it concerns."""

        def look(scenario: str, law: str, **overrides: Any) -> dict[str, Any]:
            run = self.apply(make_run(scenario, law, **overrides))
            return base(run.scenario, run.law, **run.as_dict())

        return look

    def describe(self) -> str:
        """The overrides and the runs they go to, for the evidence."""
        if self.spec:
            return f"the spec's choice ({self.label})"
        if self.criteria:
            return f"{self.label} (a cut-off or metric of the verdict: no run changes)"
        ov = ", ".join(f"{k}={thaw(v)}" for k, v in self.overrides)
        where = []
        if self.laws is not None:
            where.append("law " + "/".join(self.laws))
        if self.noisy:
            where.append("the noise scenarios")
        return f"{self.label} (--set {ov}" + (f" on {', '.join(where)}" if where else "") + ")"


NOISY = ("noise", "noise_abrupt")
PROPOSED_LAWS = ("adaptive", "barrier")


def _c(choice: str, value: Any, label: str, overrides: dict[str, Any], **kw: Any) -> Condition:
    return Condition(choice, value, label, tuple(sorted((k, freeze(v)) for k, v in overrides.items())), **kw)


def conditions(c: Context, matches: Sequence[Match] = ()) -> list[Condition]:
    """The one-at-a-time variations: for each choice the spec's value first, then the others."""
    return [
        *_sampling_conditions(c),
        *_reference_conditions(c, matches),
        *_noise_conditions(c),
        *_law_conditions(c),
        *_plant_conditions(c),
        *criterion_conditions(c),
    ]


def _sampling_conditions(c: Context) -> list[Condition]:
    """dt, and the plant's sub-steps."""
    out: list[Condition] = []
    dt = c.dt
    for v in (dt, dt / 10, dt / 100):
        out.append(_c("dt", v, f"dt = {v * 1e3:g} ms", {"scenario.dt": v}, spec=v == dt))
    for K in (1, 10, 100):  # a sampled controller at the spec's dt against a plant integrated at dt / K
        ov_k = {"scenario.plant_substeps": K} if K != 1 else {}
        out.append(_c("plant_substeps", K, f"plant sub-steps K = {K} (plant at dt/{K})", ov_k, spec=K == 1))
    return out


def _reference_conditions(c: Context, matches: Sequence[Match]) -> list[Condition]:
    """[1]'s G (with the matched bandwidth), β, and η (with the matched efforts)."""
    ctl = c.controller
    ref = ctl.get("reference", {})
    out: list[Condition] = []
    G0 = ref.get("G")
    for G in [G0] + [g for g in ([[0.5, 1]], [[2, 1]], [[5, 1]]) if g != G0]:
        out.append(
            _c("reference.G", G, f"G = {G}", {"reference.G": G}, laws=("reference",), spec=G == G0),
        )
    Gb, pole_p, pole_r = matched_bandwidth(c)
    if Gb is not None and Gb != G0:
        out.append(
            _c(
                "reference.G",
                Gb,
                f"G = {Gb} (matched bandwidth: [1]'s zero-dynamics pole −g1/g2 = {pole_r:.4g} = the slowest pole "
                f"{pole_p:.4g} of the sliding dynamics (8) at x1 = 0)",
                {"reference.G": Gb},
                laws=("reference",),
            )
        )
    b0 = float(ref.get("beta", 1))
    for b in sorted({b0, 0.2, 0.5, 2.0, 5.0}, key=lambda v: (v != b0, v)):
        out.append(
            _c("reference.beta", b, f"β = {b:g}", {"reference.beta": b}, laws=("reference",), spec=b == b0),
        )
    eta0 = float(ref.get("eta", ctl["mu"]))
    out.append(_c("reference.eta", eta0, f"η = {eta0:g} (= μ)", {}, laws=("reference",), spec=True))
    seen_eta = {eta0}
    for mt in matches:
        if mt.law == "reference" and mt.ok:
            eta = float(mt.overrides["reference.eta"])
            if eta in seen_eta:
                continue
            seen_eta.add(eta)
            out.append(
                _c(
                    "reference.eta",
                    eta,
                    f"η = {eta:.4g} (matched {EFFORT_NAMES.get(mt.measure, mt.measure)})",
                    {"reference.eta": eta},
                    laws=("reference",),
                )
            )
    return out


def _noise_conditions(c: Context) -> list[Condition]:
    """The noise's std (and its power read as the variance) and seed."""
    out: list[Condition] = []
    std0 = c.noise_std
    out.append(_c("noise", std0, f"noise std {std0:g} (power / sample_time)", {}, noisy=True, spec=True))
    power_as_variance = float(f"{c.noise_power * c.noise_sample_time:.12g}")  # then std = sqrt(power)
    out.append(
        _c(
            "noise",
            math.sqrt(c.noise_power),
            f"noise std {math.sqrt(c.noise_power):g} (power read as the variance)",
            {"scenario.noise.power": power_as_variance},
            noisy=True,
        )
    )
    seed0 = c.noise_seed
    for seed in (seed0, seed0 + 1, seed0 + 2):
        out.append(
            _c("noise.seed", seed, f"noise seed {seed}", {"scenario.noise.seed": seed}, noisy=True, spec=seed == seed0)
        )
    return out


def _law_conditions(c: Context) -> list[Condition]:
    """The law's guard, switch_fraction and switching."""
    ctl = c.controller
    out: list[Condition] = []
    g0 = str(ctl.get("guard", "readapt"))
    for g in ("readapt", "saturate"):
        ov: dict[str, Any] = {"guard": g}
        label = f"guard = {g}"
        if g == "saturate":
            ov["v_max"] = c.v_max
            label += f" (v_max = {c.v_max:g})"
        out.append(_c("guard", g, label, ov, laws=PROPOSED_LAWS, spec=g == g0))
    sf0 = float(ctl.get("switch_fraction", 1.0))
    for sf in sorted({sf0, 0.1, 0.25, 1.0}, key=lambda v: (v != sf0, v)):
        out.append(
            _c(
                "switch_fraction",
                sf,
                f"switch_fraction = {sf:g}",
                {"switch_fraction": sf},
                laws=PROPOSED_LAWS,
                spec=sf == sf0,
            )
        )
    sw0 = str(ctl.get("switching", "sign"))
    for sw in sorted({sw0, "implicit"}, key=lambda v: (v != sw0, v)):  # CONTRACT.md 5.11: no layer to choose
        out.append(_c("switching", sw, f"switching = {sw}", {"switching": sw} if sw != sw0 else {}, spec=sw == sw0))
    return out


def _plant_conditions(c: Context) -> list[Condition]:
    """The simulated plant's c."""
    out: list[Condition] = []
    c0 = float(c.plant_parameters["c"])
    for cv in sorted({c0, -0.2, -0.1, 0.0, 0.2}, key=lambda v: (v != c0, v)):
        # the simulated plant's c (CONTRACT.md 5.8): the controller keeps the spec's c and its cancellation of f
        ov_c = {"true_plant.c": cv} if cv != c0 else {}
        label = f"c = {cv:g}" if cv == c0 else f"plant c = {cv:g}"
        out.append(_c("plant.c", cv, label, ov_c, spec=cv == c0))
    return out


#: the effort measures of the matched comparison, in words
EFFORT_NAMES = {
    "control_energy": "energy",
    "peak_abs_u": "peak |u|",
    "control_total_variation": "TV(u)",
    "iae": "accuracy (IAE)",
}


def matched_bandwidth(c: Context) -> tuple[list[list[float]] | None, float, float]:
    """[1]'s G with its zero-dynamics pole at the slowest pole of the proposed law's sliding dynamics.

    On ζ = G x1 = 0 (m = 1, r = 2: g1 x + g2 y = 0 with y = x') [1]'s zero dynamics is x' = −(g1/g2) x; the
    proposed law's is (8), ẋ1 = (A11 − A12 F + A12 φ A12ᵀ P) x1, with φ = −γ at x1 = 0.  Matched bandwidth:
    g1/g2 = |the slowest pole of (8)| (g2 kept).  Returns (G or None where the shapes differ, the pole of (8),
    [1]'s pole).
    """
    G0 = c.controller.get("reference", {}).get("G")
    r = c.F.shape[1]
    A = c.A11 - c.A12 @ c.F - c.A12 @ np.diag(np.asarray(c.gamma, float).reshape(-1)) @ c.A12.T @ c.P
    ev = np.linalg.eigvals(A)
    slow = ev[int(np.argmax(ev.real))]
    if G0 is None or c.F.shape[0] != 1 or r != 2 or abs(slow.imag) > 1e-12 or slow.real >= 0:
        return None, float(slow.real), math.nan
    g2 = float(G0[0][1])
    g1 = float(f"{-slow.real * g2:.4g}")
    return [[g1, g2]], float(slow.real), -g1 / g2


def criterion_conditions(c: Context) -> list[Condition]:
    """The cut-offs and metrics of the verdicts as conditions: the spec's value and the ends of the sensible
    range (or the other metrics)."""
    out = []
    for cr in CRITERIA.values():
        name = f"threshold.{cr.name}" if not cr.name.startswith("metric.") and cr.name != "Q" else cr.name
        if cr.name == "Q":
            r = c.Q.shape[0]
            spec_q = np.asarray(c.Q, float).tolist()
            alts = [np.diag([1.0] * (r - 1) + [10.0]).tolist(), np.diag([10.0] + [1.0] * (r - 1)).tolist()]
            out.append(Condition(name, spec_q, cr.label(spec_q), (), spec=True, criteria=(("Q", None),)))
            out += [Condition(name, q, cr.label(q), (), criteria=(("Q", freeze(q)),)) for q in alts if q != spec_q]
            continue
        out.append(Condition(name, cr.value, cr.label(cr.value), (), spec=True, criteria=((cr.name, cr.value),)))
        for v in cr.sensible:
            if v != cr.value:
                out.append(Condition(name, v, cr.label(v), (), criteria=((cr.name, v),)))
    return out


# -- evaluation ----------------------------------------------------------------------------------------------


class _Recorder:
    """A lookup that remembers the runs a claim's test reads."""

    def __init__(self, base: Lookup) -> None:
        self.base = base
        self.runs: list[Run] = []

    def __call__(self, scenario: str, law: str, **overrides: Any) -> dict[str, Any]:
        self.runs.append(make_run(scenario, law, **overrides))
        return self.base(scenario, law, **overrides)


def _reads(claim: Claim, base: Lookup, c: Context) -> tuple[bool, str, list[Run], set[str]]:
    """The claim's baseline verdict and evidence, the runs its test reads and the criteria it reads."""
    rec = _Recorder(base)
    seen: set[str] = set()
    ok, ev = claim.test(rec, replace(c, criteria=_Seen(c.criteria, seen)))
    return ok, ev, list({r.key: r for r in rec.runs}.values()), seen


def claim_runs(base: Lookup, c: Context, conds: Sequence[Condition]) -> list[Run]:
    """Every run the claims read under the conditions (``base``: the metrics of the spec's own runs)."""
    out: dict[str, Run] = {}
    for claim in CLAIMS:
        _ok, _ev, used, _read = _reads(claim, base, c)
        for r in used:
            out.setdefault(r.key, r)
        for cond in conds:
            for r in used:
                if cond.applies(r) and not cond.spec:
                    run = cond.apply(r)
                    out.setdefault(run.key, run)
    return list(out.values())


def flip_value(claim: Claim, base: Lookup, c: Context, name: str) -> float | None:
    """The value of the numeric criterion ``name`` at which the claim's verdict flips (bisection over the
    criterion's search range, geometric where it is logarithmic), or None where it does not flip there."""
    cr = CRITERIA[name]
    if cr.search is None:
        return None

    def verdict(v: float) -> bool:
        return claim.test(base, replace(c, criteria={**c.criteria, name: v}))[0]

    lo, hi = cr.search
    a = verdict(lo)
    if verdict(hi) == a:
        return None
    for _ in range(60):
        mid = math.sqrt(lo * hi) if cr.log else (lo + hi) / 2
        if verdict(mid) == a:
            lo = mid
        else:
            hi = mid
    return math.sqrt(lo * hi) if cr.log else (lo + hi) / 2


def _flip_text(claim: Claim, base: Lookup, c: Context, name: str) -> str:
    cr = CRITERIA[name]
    if cr.search is None:
        return ""
    v = flip_value(claim, base, c, name)
    if v is None:
        return f"; the verdict does not flip for {cr.what} in [{cr.search[0]:g}, {cr.search[1]:g}]"
    return f"; the verdict flips at {cr.what} = {v:.4g}"


@dataclass(frozen=True)
class Verdict:
    """A claim's baseline verdict and its verdict under each condition that concerns it."""

    claim: Claim
    baseline: bool
    evidence: str
    conditions: tuple[tuple[Condition, bool, str], ...]
    not_evaluated: tuple[tuple[Condition, str], ...] = ()

    @property
    def baseline_verdict(self) -> str:
        return "holds" if self.baseline else "fails"

    @property
    def verdict(self) -> str:
        seen = {ok for _, ok, _ in self.conditions} | {self.baseline}
        return "depends" if len(seen) > 1 else self.baseline_verdict

    def flips(self) -> list[tuple[Condition, bool, str]]:
        """The conditions under which the verdict is not the baseline's."""
        return [x for x in self.conditions if x[1] != self.baseline]

    def depends_on(self) -> list[str]:
        return list(dict.fromkeys(cond.choice for cond, _, _ in self.flips()))

    def as_json(self) -> dict[str, Any]:
        return {
            "id": self.claim.id,
            "figure": self.claim.figure,
            "statement": self.claim.statement,
            "baseline_verdict": self.baseline_verdict,
            "verdict": self.verdict,
            "conditions": [
                {
                    "choice": cond.choice,
                    "value": cond.value,
                    "verdict": "holds" if ok else "fails",
                    "evidence": f"{cond.describe()}: {ev}",
                }
                for cond, ok, ev in self.conditions
            ],
        }


@dataclass(frozen=True)
class Study:
    """The verdicts of every claim, the conditions tried and the matched-effort baselines."""

    verdicts: tuple[Verdict, ...]
    conditions: tuple[Condition, ...]
    matches: tuple[Match, ...] = ()

    def claims_json(self) -> dict[str, Any]:
        """``claims.json`` (CONTRACT.md 5.6)."""
        return {"claims": [v.as_json() for v in self.verdicts]}


def _checked(base: Lookup) -> Lookup:
    def look(scenario: str, law: str, **overrides: Any) -> dict[str, Any]:
        try:
            met = base(scenario, law, **overrides)
        except KeyError:
            raise NotEvaluated(f"{make_run(scenario, law, **overrides).key} was not run") from None
        if met.get("status") != "ok":
            raise NotEvaluated(f"{make_run(scenario, law, **overrides).key}: {met.get('status')}")
        return met

    return look


def evaluate(base: Lookup, c: Context, conds: Sequence[Condition], matches: Sequence[Match] = ()) -> Study:
    """Every claim under the spec's choices and under each condition that changes a run it reads or a
    cut-off or metric its verdict rests on (the evidence of those gives the value at which the verdict flips)."""
    base = _checked(base)
    out = []
    for claim in CLAIMS:
        ok, ev, used, read = _reads(claim, base, c)
        flips = "".join(_flip_text(claim, base, c, k) for k in sorted(read) if k in CRITERIA)
        rows: list[tuple[Condition, bool, str]] = []
        skipped: list[tuple[Condition, str]] = []
        for cond in conds:
            if not cond.concerns(used, read):
                continue
            flip = "".join(_flip_text(claim, base, c, k) for k, _ in cond.criteria)
            if cond.spec:
                rows.append((cond, ok, ev + flip))
                continue
            try:
                cok, cev = claim.test(cond.lookup(base), cond.context(c))
            except NotEvaluated as exc:
                skipped.append((cond, str(exc)))
                continue
            rows.append((cond, cok, cev + flip))
        out.append(Verdict(claim, ok, ev + flips, tuple(rows), tuple(skipped)))
    return Study(tuple(out), tuple(conds), tuple(matches))


# -- results.md ------------------------------------------------------------------------------------------------


def _verdict_cell(v: Verdict) -> str:
    if v.verdict != "depends":
        return f"**{v.verdict}**"
    return f"**depends** on {', '.join(v.depends_on())}"


def _flips_cell(v: Verdict) -> str:
    flips = v.flips()
    if not flips:
        n = len({cond.choice for cond, _, _ in v.conditions})
        return f"none: the same verdict under every variation tried ({n} choice{'s' if n != 1 else ''})"
    parts = []
    for cond, ok, ev in flips:
        parts.append(f"{cond.label}: {'holds' if ok else 'fails'} ({ev})")
    return "; ".join(parts)


def claims_table(study: Study) -> str:
    """The claims table of results.md: baseline verdict and evidence, verdict, and what flips it."""
    head = [
        "| claim | figure | statement | under the spec's choices | verdict | what flips it (one choice at a time) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    rows = [
        "| "
        + " | ".join(
            _cell(x)
            for x in (
                f"`{v.claim.id}`",
                v.claim.figure or "—",
                f"{v.claim.statement} (test: {v.claim.criterion})",
                f"**{v.baseline_verdict}**: {v.evidence}",
                _verdict_cell(v),
                _flips_cell(v),
            )
        )
        + " |"
        for v in study.verdicts
    ]
    return "\n".join(head + rows) + "\n"


WHY = {
    "dt": "the paper gives no sample time or solver; the sampled sign law's band scales with dt",
    "plant_substeps": "the paper gives no solver: the plant integrated finer than the controller samples "
    "(the same 1 ms controller) separates sampling from integration error",
    "reference.G": "[1]'s surface is reconstructed; G sets its zero dynamics ẋ = −(g1/g2) x",
    "reference.beta": "[1]'s weight of the derivative term is not known",
    "reference.eta": "[1]'s switching gain: = μ in the spec; matched to the proposed law's effort (below)",
    "noise": "'power 0.0001' read as the PSD of Simulink's band-limited white noise, or as the variance",
    "noise.seed": "one noise realisation is one sample of the claim",
    "guard": "what (24) does when |σ| ≥ ε is not in the paper; the guard is ours",
    "switch_fraction": "(22) reads 1; 0.5 was set to μ dt / ε at dt = 1 ms",
    "switching": "the paper's sgn, or the implicit (backward-Euler) multiplier of CONTRACT.md 5.11, which needs "
    "no boundary layer (docs/chattering.md)",
    "plant.c": "c of (34) is not given; the plant's c is varied (true_plant.c), the controller keeps the spec's, "
    "so its cancellation of f is off by (c - c0) x y",
    "Q": "Q of (3) is not printed; P is re-solved for each Q > 0 (the analytic claim of Theorem 1 only)",
    "threshold.margin": "ours: the relative difference below which a comparison is a tie",
    "threshold.converge_fraction": "ours: 'converges to zero' over a finite horizon needs a band",
    "threshold.insensitive": "ours: 'not sensitive' needs a cut-off on the gain's growth",
    "threshold.chatter_fraction": "ours: 'no chattering' needs a cut-off on the sign changes of u",
    "threshold.cover": "ours: 'estimates the bound' needs a share of samples where v̂ ≥ |w|",
    "threshold.robust_ratio": "ours: 'robust' needs a cut-off on how much worse the abrupt change may make x1",
    "threshold.rate_fraction": "ours: how much of ρ the measured decay rate must reach",
    "threshold.reach_lag": "ours: a sampled loop reaches σ = 0 at a sample, not at |σ(0)|/μ",
    "metric.fig2_fast": "'fast' names no metric",
    "metric.fig2_accurate": "'accurate' names no metric",
    "metric.fig4": "'fast convergence rate' of two surfaces in different units: time to 0, to 0.1 of each one's own "
    "initial value, or to the level ε the figure shows",
    "metric.fig6": "'better transient and steady-state input' names no metric",
    "metric.fig7": "'faster and better' names no metric",
}


def conditions_table(study: Study) -> str:
    by: dict[str, list[Condition]] = {}
    for cond in study.conditions:
        by.setdefault(cond.choice, []).append(cond)
    rows = [
        "| choice | the spec's value | also tried | runs it changes | why it is open |",
        "| --- | --- | --- | --- | --- |",
    ]
    for choice, cs in by.items():
        spec = [x.label for x in cs if x.spec]
        other = [x.label for x in cs if not x.spec]
        c0 = cs[-1]
        where = "law " + "/".join(c0.laws) if c0.laws else "every law"
        if c0.noisy:
            where += ", the noise scenarios"
        if c0.criteria:
            where = "none: a cut-off or metric of the verdicts"
        rows.append(
            "| "
            + " | ".join(
                _cell(x)
                for x in (f"`{choice}`", ", ".join(spec) or "—", ", ".join(other) or "—", where, WHY.get(choice, ""))
            )
            + " |"
        )
    return "\n".join(rows) + "\n"


#: the numbers shown per variation: (scenario, law, metric, heading)
EFFECT_COLUMNS = (
    ("nominal", "adaptive", "iae", "proposed: IAE"),
    ("nominal", "adaptive", "residual_x1", "proposed: residual abs x1"),
    ("noise", "adaptive", "iae", "proposed, noise: IAE"),
    ("noise", "adaptive", "peak_abs_u", "proposed, noise: peak abs u"),
    ("noise", "adaptive", "guard_episodes", "proposed, noise: guard episodes"),
    ("nominal", "reference", "iae", "[1]: IAE"),
    ("nominal", "reference", "residual_x1", "[1]: residual abs x1"),
    ("nominal", "reference", "settling_time", "[1]: settle x1 [s]"),
    ("noise", "reference", "iae", "[1], noise: IAE"),
)


def effects_table(m: Lookup, study: Study) -> str:
    """The main numbers under each variation (nominal unless the heading says noise)."""
    head = ["variation", *(h for *_, h in EFFECT_COLUMNS)]
    rows = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    look = _checked(m)
    spec = [x for x in study.conditions if x.spec][:1]  # every spec row is the same: show it once
    # a cut-off or metric of the verdicts changes no run: it has no row here
    for cond in spec + [x for x in study.conditions if not x.spec and not x.criteria]:
        lm = cond.lookup(look)
        cells = ["the spec's own choices" if cond.spec else cond.label]
        for scen, law, key, _h in EFFECT_COLUMNS:
            try:
                v = lm(scen, law)[key]
            except NotEvaluated:
                cells.append("not run")
                continue
            cells.append(str(v) if key == "guard_episodes" else _f(v))
        rows.append("| " + " | ".join(_cell(x) for x in cells) + " |")
    return "\n".join(rows) + "\n"


def _not_evaluated(study: Study) -> str:
    lines = []
    for v in study.verdicts:
        for cond, why in v.not_evaluated:
            lines.append(f"- `{v.claim.id}` under {cond.label}: not evaluated ({why})")
    return "\n".join(dict.fromkeys(lines))


# -- the ablation (contributions (i)-(iv)) ---------------------------------------------------------------


def _rel(new: Any, base: Any) -> float | None:
    if new is None or base is None or base == 0:
        return None
    rel: float = (new - base) / abs(base)
    return rel


def _effect(new: Any, base: Any, what: str) -> str:
    """Plain words for an ablation: ``new`` without the contribution, ``base`` with it (an error measure)."""
    d = _rel(new, base)
    if d is None:
        return f"{what} {_f(new)} without it vs {_f(base)} with it"
    if abs(d) < TOLERANCE:
        return f"{what} changes by {d:+.1%} without it (no measurable effect)"
    return f"{what} is {d:+.1%} without it ({'it helps' if d > 0 else 'it hurts'})"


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

        def eff(ablated: dict[str, Any], s: str, key: str, label: str, base: dict[str, Any] = base) -> str:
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


def _counts(study: Study) -> str:
    n = {k: sum(v.verdict == k for v in study.verdicts) for k in VERDICTS}
    b = sum(v.baseline for v in study.verdicts)
    return (
        f"{len(study.verdicts)} claims; under the spec's own choices {b} hold and {len(study.verdicts) - b} fail; "
        f"over the variations {n['holds']} hold throughout, {n['fails']} fail throughout and {n['depends']} depend "
        "on a choice"
    )


def results_markdown(m: Lookup, c: Context, study: Study, sections: Sequence[str] = ()) -> str:
    """The whole ``results.md``: the claims with their conditions, ``sections`` (side by side, fair
    comparison, figure notes) and the ablation of the contributions."""
    skipped = _not_evaluated(study)
    return "\n".join(
        [
            "# Results: where the paper holds and where not",
            "",
            "Written by `smcgen paper` from its own runs; `docs/results.md` is a copy of `OUT/results.md` "
            "(`smcgen paper -o /tmp/paper_out && cp /tmp/paper_out/results.md docs/results.md`), and "
            "`OUT/claims.json` holds the same verdicts with every condition (CONTRACT.md 5.6). "
            f"Artifacts: {c.source}; backend {c.backend}. The spec's runs: dt = {c.dt:g} s, t_final = {c.t_final:g} s "
            f"({c.steps} samples), sampled-data controller with zero-order hold, one RK4 plant step per sample "
            "(CONTRACT.md section 3). Proposed = law `adaptive` (21)-(24) with the gains of 4.2; [1] = the "
            "reconstruction of the reference method (docs/reference_method.md) with the same sample time, p/q, "
            "η = μ, k(0) = v_a(0) and rate = Γ. The fixed law (13) gets the true bound of each run "
            f"({c.true_bound['nominal']:g}, or {c.true_bound['abrupt']:g} with the abrupt change). Noise of 4.3 (a): "
            "Simulink's band-limited white noise, variance power / sample_time, i.e. std "
            f"{c.noise_std:.3g} on every measured state; the other reading (power as the variance: std "
            f"{math.sqrt(c.noise_power):.3g}) is the condition `noise` below.",
            "",
            "## The claims of the paper, and what their verdicts depend on",
            "",
            f"{_counts(study)}. Each claim is tested under the spec's own choices (the baseline verdict, with "
            "its evidence) and again with one choice the paper leaves open set to another value (the "
            "conditions, all through the public override API, `--set KEY=VALUE`); its verdict is "
            "**depends** where these one-at-a-time variations disagree, and the last column lists the "
            f"variations that flip it. Comparisons need a margin of more than {TOLERANCE:.0%} to be won "
            "(a smaller difference is a tie, which is not 'better'). The claims are those of the abstract, of "
            "sections 3 and 4 and of the conclusion that a run or a computation can decide (docs/claims.md). "
            "A verdict's own cut-off or choice of metric (the tie margin, the insensitivity ratio, the coverage "
            "of |w| by v̂, 'fast' as settling time or IAE, ...) is a condition too (`threshold.*`, `metric.*`): "
            "it is tried at the ends of a sensible range or at the other metrics, changes no run, and the "
            "evidence gives the value at which the verdict flips.",
            "",
            claims_table(study),
            "### The variations",
            "",
            "Each row is one choice; every other choice stays the spec's. A choice is tried on a claim only "
            "where it changes a run the claim reads (the [1] choices do not touch claims about the proposed "
            "law alone, the noise choices only touch the noise scenarios).",
            "",
            conditions_table(study),
            "What the variations do to the main numbers (the nominal scenario unless the column says noise; "
            "a variation of [1] leaves the proposed law's columns as they are, and the other way round):",
            "",
            effects_table(m, study),
            "**dt and plant sub-steps**: the `dt` condition changes the controller's sample time and the "
            "plant's integration step together; `plant_substeps` keeps the controller at the spec's dt and "
            "integrates the plant with K RK4 steps per sample (CONTRACT.md 5.5), so a verdict that flips with "
            "dt but not with K flips through the sampling, not through the integration.",
            "",
            (skipped + "\n") if skipped else "",
            *sections,
            "**Gains chosen by optimisation instead of by hand**: `smcgen tune` (docs/tune.md) tunes μ, Γ, ε and F "
            "through the compiled loop against held-out Monte Carlo draws; the chattering-against-accuracy "
            "trade-off it measures on this plant, and what its default objective leaves out (peak |u|, whether "
            "the loop slides), are tabulated there.",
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
            "The full tables are `metrics.md` and `ablation.md` beside this file (CSV: `metrics.csv`, "
            "`ablation.csv`); every run with its overrides and metrics is in `runs.json`.",
            "",
        ]
    )
