"""The paper audit: ``docs/paper_audit.md``, generated, never typed.

For each place where the paper is ambiguous, inconsistent or wrong: what the
paper says, what the tool computes, the decision taken and a command that
reproduces the evidence.  Every number in the file is computed here, from the
paper spec (the packaged copy of ``derivation/plasma_torch.toml`` unless ``--spec``
says otherwise), the checks of :mod:`smcgen.verify` and the open-loop analysis of
:mod:`smcgen.apps.paper.chaos`.

Usage (paths relative to the current folder)::

    python -m smcgen.apps.paper.audit                 # (re)write docs/paper_audit.md
    python -m smcgen.apps.paper.audit -o FILE         # write FILE instead
    python -m smcgen.apps.paper.audit --item P        # print one item
    python -m smcgen.apps.paper.audit --check         # exit 1 if docs/paper_audit.md is not current

:func:`write_audit` is what ``smcgen paper`` calls.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import sympy as sp

import smcgen
from smcgen import (
    Check,
    Design,
    SmcgenError,
    SpecError,
    acl_exact,
    atomic_write,
    disturbance_bound,
    exact_P,
    numeric_values,
    parse_spec,
    solve_P_exact,
)

from .chaos import OpenLoopResult, open_loop
from .data import PAPER_P, PAPER_SPEC, packaged_spec

__all__ = ["DEFAULT_OUT", "MODULE", "Audit", "AuditItem", "build_audit", "main", "render", "write_audit"]

#: where ``python -m smcgen.apps.paper.audit`` writes, relative to the current folder
DEFAULT_OUT = Path("docs") / "paper_audit.md"
MODULE = "python -m smcgen.apps.paper.audit"
VERIFY = f"smcgen verify {PAPER_SPEC.as_posix()}"


@dataclass(frozen=True)
class AuditItem:
    """One audited place of the paper."""

    key: str
    title: str
    paper: str
    tool: str
    decision: str
    evidence: tuple[str, ...]
    table: str = ""  # optional Markdown table after the item

    def markdown(self, number: int) -> str:
        ev = "; ".join(f"`{e}`" for e in self.evidence)
        text = (
            f"### {number}. {self.title} (`{self.key}`)\n\n"
            f"- **Paper:** {self.paper}\n- **Tool:** {self.tool}\n- **Decision:** {self.decision}\n"
            f"- **Evidence:** {ev}\n"
        )
        return text + ("\n" + self.table + "\n" if self.table else "")


def _given(value: Any, key: str) -> Any:
    """``value``, or a SpecError naming ``key`` where the spec does not give it (the proposed law's keys)."""
    if value is None:
        raise SpecError(f"the audit of the paper needs controller.{key}, which the spec does not give")
    return value


def _num(value: Any, key: str) -> float:
    return float(_given(value, key))


def _fmt(v: float, digits: int = 4) -> str:
    return f"{v:.{digits}g}"


def _mat(M: Any) -> str:
    M = sp.Matrix(M)
    rows = [
        "[" + ", ".join(str(v) if isinstance(v, sp.Rational) else _fmt(float(v)) for v in M.row(i)) + "]"
        for i in range(M.rows)
    ]
    return "[" + ", ".join(rows) + "]"


class Audit:
    """Everything the items need, computed once (the open-loop runs lazily).

    ``spec_path`` None is the paper spec shipped with the package.
    """

    def __init__(
        self,
        spec_path: str | Path | None = None,
        *,
        design: Design | None = None,
        checks: Sequence[Check] | None = None,
    ) -> None:
        if design is not None:
            self.spec_path = Path(PAPER_SPEC) if spec_path is None else Path(spec_path)
            self.spec = design.spec
        elif spec_path is None:
            with packaged_spec() as path:
                self.spec = smcgen.load_spec(path)
            self.spec_path = Path(PAPER_SPEC)
        else:
            self.spec_path = Path(spec_path)
            self.spec = smcgen.load_spec(self.spec_path)
        # derived and checked when an item first needs them (an item about notation needs neither)
        self._design, self._checks = design, checks

    @cached_property
    def design(self) -> Design:
        return smcgen.derive(self.spec) if self._design is None else self._design

    @cached_property
    def checks(self) -> dict[str, Check]:
        checks = smcgen.run_checks(self.design) if self._checks is None else self._checks
        return {c.name: c for c in checks}

    def check(self, name: str) -> str:
        c = self.checks[name]
        return f"{c.name} [{c.status.upper()}]: {c.detail}"

    @cached_property
    def printed_P(self) -> tuple[Design, dict[str, Check]]:
        raw = copy.deepcopy(self.spec.raw)
        raw["controller"].pop("Q")
        raw["controller"]["P"] = PAPER_P
        d = smcgen.derive(parse_spec(raw, source="paper P"))
        return d, {c.name: c for c in smcgen.run_checks(d)}

    @cached_property
    def open_loop(self) -> dict[str, OpenLoopResult]:
        return {
            "unforced": open_loop(self.spec, forced=False),
            "forced": open_loop(self.spec, forced=True),
            "unforced_c0": open_loop(self.spec, forced=False, parameters={"c": 0}),
            "forced_c0": open_loop(self.spec, forced=True, parameters={"c": 0}),
        }

    def acl_exact(self) -> sp.Matrix:
        return acl_exact(self.design)


# --------------------------------------------------------------------------- items


def _item_P(a: Audit) -> AuditItem:
    Acl = a.acl_exact()
    P, _, how = exact_P(a.design)
    if P is None:
        raise SpecError(f"audit item P needs the exact solution of (3): {how}")
    Pp = sp.Matrix(PAPER_P).applyfunc(lambda v: sp.Rational(repr(v)))
    Q3 = -(Acl.T * Pp + Pp * Acl)
    QT = -(Acl * Pp + Pp * Acl.T)
    PT = solve_P_exact(Acl.T, sp.eye(Acl.rows))  # Acl X + X Acl^T = -I: MATLAB's lyap(Acl, I)
    if PT is None:
        raise SpecError("audit item P: the transposed equation Acl X + X Acl^T = -I has no unique exact solution")
    diffs = [abs(x - y) for x, y in zip(PT, Pp, strict=True)]
    k = int(np.argmax([float(v) for v in diffs]))
    dPT, worst = float(diffs[k]), f"{float(PT[k]):g} printed as {float(Pp[k]):g}"
    rel = float(np.linalg.norm(a.design.lyap.P - np.array(P, float)) / np.linalg.norm(np.array(P, float)))
    minors = [Q3[:k, :k].det() for k in (1, 2)]
    _, ch = a.printed_P
    failed = [c for c in ch.values() if not c.passed]
    eq = sorted({c.equation for c in failed})
    F = a.spec.controller.F.tolist()
    return AuditItem(
        "P",
        "The printed P of section 4.2",
        f"with F = {F} and (3), P = {PAPER_P}.",
        f"(3) as printed, (A11 - A12F)^T P + P(A11 - A12F) = -Q with Q = I, has the exact solution P = {_mat(P)} "
        f"(SymPy, rational); control.lyap's P differs from it by {rel:.2g} (relative). The printed "
        f"P gives Q = -(Acl^T P + P Acl) = {_mat(Q3)} (leading minors {', '.join(str(m) for m in minors)}: not "
        f"positive definite), so it solves (3) for no Q > 0. It is the solution of the transposed equation "
        f"Acl X + X Acl^T = -I, i.e. MATLAB's lyap(A11 - A12F, eye(2)), exactly X = {_mat(PT)}, rounded: it "
        f"differs from the printed P by at most {_fmt(dPT)} ({worst}); with the printed P that "
        f"equation gives Q = {_mat(QT)}. With the printed P, verify fails {len(failed)} checks "
        f"({', '.join(c.name for c in failed)}; equations {', '.join(eq)}).",
        "solve P from (3) as printed (Q = I); the printed P is kept as a test spec that verify must reject.",
        ("smcgen verify tests/specs/paper_printed_P.toml", f"{MODULE} --item P"),
    )


def _item_f(a: Audit) -> AuditItem:
    rf = a.design.rf
    return AuditItem(
        "f_shape",
        "The shape of f(x) in (36)",
        "f(x) = [-cxy; -x^3] is printed as a 2-vector, while x2 = z is scalar (m = 1) and f enters the z equation.",
        f"from the ODEs (34) the regular form gives f(x) = {sp.sstr(rf.f[0])} (m = {a.design.m} entry), "
        f"A21 = {sp.sstr(rf.A21.tolist())}, A22 = {sp.sstr(rf.A22.tolist())}, B = {sp.sstr(rf.B.tolist())}; "
        f"{a.check('regular_form_1_2')}",
        "f is the sum of the two printed entries; the spec gives the ODEs (34) and the blocks are derived from them.",
        (VERIFY, f"{MODULE} --item f_shape"),
    )


def _item_phi(a: Audit) -> AuditItem:
    d = a.design
    g = float(a.spec.controller.gamma[0])
    x10 = np.array(a.spec.scenario().x0[: d.n - d.m])
    ours = -g * math.exp(-1.0)
    elementwise = -g * math.exp(-float(len(x10)))
    half = x10 / 2
    ours_h = -g * math.exp(-float(half @ half) / float(x10 @ x10))
    elem_h = -g * math.exp(-float(np.sum((half / x10) ** 2)))
    return AuditItem(
        "phi_vector",
        "The reading of (6) for a vector x1, and what phi does",
        "phi_i = -gamma_i exp(-(x1/x1_0)^2) with x1 in R^(n-m) and x1_0 'the initial state of x1'; the text says "
        "phi goes 'from zero to the negative value -gamma_i as x1 goes from the initial value to the origin'.",
        f"(x1/x1_0)^2 is not defined for vectors. The tool reads it as |x1|^2/|x1_0|^2: phi(x1_0) = -gamma/e = "
        f"{_fmt(ours)}, phi(x1_0/2) = {_fmt(ours_h)}. The elementwise reading sum_j (x1_j/x1_0j)^2 would give "
        f"phi(x1_0) = -gamma e^-{len(x10)} = {_fmt(elementwise)}, phi(x1_0/2) = {_fmt(elem_h)}, and divides by "
        f"zero when a component of x1(0) is 0. Neither reading is 'zero' at x1(0). {a.check('phi_5_6')}",
        "the norm ratio |x1|^2/|x1_ref|^2, with x1_ref = x1(0) by default (controller.x1_ref in the spec); "
        "|x1_ref| = 0 is a spec error.",
        (VERIFY, f"{MODULE} --item phi_vector"),
    )


def _item_c(a: Audit) -> AuditItem:
    pl = a.spec.plant
    ol = a.open_loop
    A = np.array(
        sp.Matrix(pl.dynamics)
        .jacobian(sp.Matrix(pl.x))
        .xreplace(pl.parameter_values)
        .xreplace({s: 0 for s in pl.x})
        .xreplace({s: 0 for s in pl.u + pl.w}),
        float,
    )
    eig = np.sort_complex(np.linalg.eigvals(A))
    a_, b_ = _given(a.spec.controller.exponent, "exponent")
    pa, pb, pc = (float(pl.parameters[k]) for k in ("a", "b", "c"))
    return AuditItem(
        "c_and_ab",
        "The plant parameter c and the meaning of a, b in section 4.2",
        "(34) has parameters a, b, c; section 4.2 lists 'a = 5, b = 3' among the control parameters (gamma, omega, "
        "epsilon, mu), and (12) uses the same letters for the exponent a/b; c is never given.",
        f"the spec uses a = {pa:g}, b = {pb:g} in the plant and the exponent {a_}/{b_} in (12) (both readings of "
        f"4.2 at once) and chooses c = {pc:g}. The open-loop linearisation at the origin has eigenvalues "
        f"{', '.join(f'{complex(e):.4g}' for e in eig)}. From the paper's x0, with c = {pc:g}: "
        f"{ol['unforced'].verdict()}; with c = 0: {ol['unforced_c0'].verdict()} (item 'chaos').",
        f"keep a = {pa:g}, b = {pb:g} for both the plant and the exponent and c = {pc:g} "
        "(derivation/plasma_torch.toml says why); the controller cancels f exactly, so c changes the closed loop "
        f"only through noise and sampling. The open-loop behaviour with c = {pc:g} is a finding: the plant from "
        "x0 is a chaotic transient that escapes, not a bounded chaotic attractor.",
        (f"{MODULE} --item c_and_ab", f"{MODULE} --item chaos"),
    )


def _item_fraktur(a: Audit) -> AuditItem:
    c = a.spec.controller
    return AuditItem(
        "fraktur",
        "The Fraktur I in section 4.2",
        "the parameter list ends with 'and \u2111 = 0.3'; no symbol \u2111 appears in sections 2-3.",
        f"the only gain of (21)-(24) not otherwise given is the adaptation rate Gamma of (23); the spec sets "
        f"Gamma = {_num(c.Gamma, 'Gamma'):g} (and va0 = {_num(c.va0, 'va0'):g} from 4.1).",
        "read \u2111 as Gamma of (23).",
        ("grep -n Gamma derivation/plasma_torch.toml",),
    )


def _item_kappa(a: Audit) -> AuditItem:
    return AuditItem(
        "kappa",
        "kappa in V3 of Theorem 3",
        "V3 = 0.5(sigma^T sigma + kappa^-1 (v_a - v)^2) with 'kappa and v positive constants'; (27) needs "
        "kappa^-1 Gamma < 1; kappa is never given.",
        f"kappa is a proof device only (no law uses it); the check samples kappa in (Gamma, 10 Gamma]. "
        f"{a.check('lyapunov_v3_25_28')}",
        "no kappa in the spec; the V3 inequalities are checked for sampled kappa > Gamma.",
        (VERIFY,),
    )


def _item_eq28(a: Audit) -> AuditItem:
    return AuditItem(
        "eq28",
        "The min{} of (28) contains |sigma|, and the step to |v_a - v|",
        "Omega = min{sqrt(2)(v - |w|), sqrt(2 kappa)(1 - Gamma/kappa)|sigma|} and V3' <= -Omega V3^0.5, from "
        "-(1 - Gamma/kappa)(v_a - v)|sigma| <= -... |v_a - v|.",
        "Omega -> 0 as sigma -> 0, so (28) is not a finite-time bound; the step replacing (v_a - v) by |v_a - v| "
        f"holds only for v_a >= v. {a.check('lyapunov_v3_25_28')}",
        "report it (the checks mark the step as a finding); the implementation does not depend on it.",
        (VERIFY,),
    )


def _tbar_numbers(a: Audit) -> tuple[float, float, float, float]:
    c = a.spec.controller
    sc = a.spec.scenario()
    eps, mu = _num(c.epsilon, "epsilon"), _num(c.mu, "mu")
    h = (_num(c.va0, "va0") + mu + disturbance_bound(a.design, sc.name)) * sc.dt
    return eps, h, (eps - h) / h if h < eps else float("nan"), float(c.switch_fraction)


def _noise_s_std(a: Audit, name: str) -> float:
    """std of s = C1 n1 + n2 from the scenario's measurement noise alone, at x = 0."""
    nz = a.spec.scenarios[name].noise
    if nz is None:
        return 0.0
    power = list(nz.power) if len(nz.power) > 1 else [nz.power[0]] * a.design.n
    std = np.sqrt(np.asarray(power, float) / nz.sample_time)
    d = a.design
    vals = numeric_values(d)
    C1 = np.array(d.C1.xreplace(vals).xreplace({s: 0 for s in d.spec.plant.x}), float)
    r = d.n - d.m
    cov = C1 @ np.diag(std[:r] ** 2) @ C1.T + np.diag(std[r:] ** 2)
    return float(math.sqrt(float(np.max(np.diag(cov)))))


def _band_caveat(a: Audit) -> str:
    """What the quasi_sliding_band check leaves out: the measurement noise of the noisy scenarios."""
    c = a.checks["quasi_sliding_band"]
    noisy = [k for k, sc in a.spec.scenarios.items() if sc.noise is not None]
    if not noisy or "measurement noise" in c.detail:
        return ""
    eps = _num(a.spec.controller.epsilon, "epsilon")
    parts = ", ".join(f"{k}: std(s) = {_fmt(_noise_s_std(a, k))}" for k in noisy)
    return (
        f" Note: that band is noise-free (only |w| and dt enter it), so for the scenarios with measurement noise it "
        f"proves nothing about the barrier phase: the noise alone moves s by {parts}, against epsilon = {_fmt(eps)}, "
        "so the measured |sigma| leaves the band, the guard engages and (24) spikes (item 'noise'; "
        "`smcgen paper` counts the guard episodes, claim thm34_barrier_holds_noise of results.md)."
    )


def _item_tbar(a: Audit) -> AuditItem:
    eps, h, lo, sf = _tbar_numbers(a)
    return AuditItem(
        "tbar",
        "The switching time t-bar of (22)",
        "vhat = v_a for 0 < t <= t-bar and v_psb for t > t-bar, with t-bar 'the time that the states are moved "
        "to the neighborhood epsilon of sigma'; what happens if |sigma| leaves that neighbourhood is not said.",
        f"read literally (switch at the first sample with |sigma| <= epsilon = {_fmt(eps)}), the sample lands "
        f"anywhere in (epsilon - h, epsilon] with h = (v_a(0) + mu + |w|) dt = {_fmt(h)} (scenario "
        f"{a.spec.scenario().name}), where v_psb = |sigma|/(epsilon - |sigma|) is anywhere from {_fmt(lo)} to "
        f"infinity; with switch_fraction = {sf} the switch happens at |sigma| <= {_fmt(sf * eps)} where "
        f"v_psb <= {_fmt(sf / (1 - sf)) if sf < 1 else 'infinity'}. {a.check('switch_rule_22')}; "
        f"{a.check('quasi_sliding_band')}.{_band_caveat(a)}",
        f"a state-based switch with a latched mode: switch when |sigma_k| <= switch_fraction epsilon "
        f"(switch_fraction = {sf} in the paper spec; 1 is the literal reading and is allowed), and a guard "
        f"('{a.spec.controller.guard}') when |sigma| >= epsilon in the barrier phase (CONTRACT section 3).",
        (VERIFY, f"{MODULE} --item tbar"),
    )


def _item_eq20(a: Audit) -> AuditItem:
    ab = _given(a.spec.controller.exponent, "exponent")
    return AuditItem(
        "eq20",
        "The reaching time (17)-(20) with 1 < a/b < 2",
        f"from sigma = 0, t_s = t0 + s(t0)^(1-a/b)/(omega(1-a/b)) (20), with a/b = {ab[0]}/"
        f"{ab[1]}; section 4 says s 'is converged to zero in the finite time'.",
        a.check("reaching_time_17_20"),
        "report it; the tool simulates (12) as written (a/b from the spec) and does not claim finite-time "
        "convergence of s. A spec can choose any odd a, b with 1 < a/b < 2.",
        (VERIFY,),
    )


def _item_noise(a: Audit) -> AuditItem:
    sc = a.spec.scenarios["noise"]
    nz = sc.noise
    if nz is None:
        raise SpecError("audit item noise: the spec's scenario 'noise' has no [scenario.noise.noise] table")
    std = [math.sqrt(p / nz.sample_time) for p in nz.power]
    d = a.design
    vals = numeric_values(d)
    C1 = np.array(d.C1.xreplace(vals).xreplace({s: 0 for s in d.spec.plant.x}), float).ravel()
    s_std = math.sqrt(float(np.sum((C1 * std[0]) ** 2)) + std[-1] ** 2)
    eps = _num(a.spec.controller.epsilon, "epsilon")
    inside = math.erf(eps / (s_std * math.sqrt(2)))
    return AuditItem(
        "noise",
        "The measurement noise of section 4.3",
        "'measurement noise is considered as a bound-limited noise (power 0.0001, sample time 0.01)'; which "
        "states are measured is not said.",
        f"Simulink's band-limited white noise holds a Gaussian for each sample_time with variance power/"
        f"sample_time: std = {', '.join(_fmt(s) for s in std)} on each state (x(0) = {list(sc.x0)}). At x = 0 "
        f"the noise alone gives s = C1 n1 + n2 with C1 = {np.array2string(C1, precision=4)}: std(s) = "
        f"{_fmt(s_std)}, so |sigma| < epsilon = {_fmt(eps)} holds for only {_fmt(100 * inside, 3)} % of the "
        "noise draws: the barrier phase cannot hold |sigma| < epsilon under this noise, and the guard engages.",
        "band-limited white noise on every measured state, y = x + n (CONTRACT section 3); the guard policy "
        "decides what happens when |sigma| >= epsilon.",
        (f"{MODULE} --item noise", "smcgen simulate derivation/plasma_torch.toml --scenario noise"),
    )


def _item_eq9(a: Audit) -> AuditItem:
    return AuditItem(
        "eq9",
        "The typo in (9)",
        "V1' = x1^T({A11^T + (phi P A12 - F^T) A12^T} + P{A11 + A12(phi A12^T P - F)}) x1.",
        a.check("paper_9_as_printed") + "; " + a.check("lyapunov_derivative_10"),
        "the first brace needs its right factor P (x1'^T P x1); (10) follows from the corrected (9) and (3).",
        (VERIFY,),
    )


def _item_eq11(a: Audit) -> AuditItem:
    return AuditItem(
        "eq11",
        "The strict inequality in (11)",
        "V1' <= -x1^T Q x1 < -rho V1 < 0 with rho = lambda_min(Q)/lambda_max(P).",
        a.check("decay_11"),
        "read the middle '<' as '<='; exponential convergence of (8) still follows.",
        (VERIFY,),
    )


def _item_eq31(a: Audit) -> AuditItem:
    return AuditItem(
        "eq31",
        "'Substituting the control signal (31)' before (32)",
        "(32) is obtained by 'substituting the control signal (31)' into (31); (31) is V4', the control signal "
        "is (29).",
        a.check("sigma_dot_29"),
        "read (29); the cancellation that (32) needs is the identity checked for (29).",
        (VERIFY,),
    )


def _item_vpsb0(a: Audit) -> AuditItem:
    return AuditItem(
        "vpsb0",
        "v_psb(0) = 0 in (30)-(31), and the derivative of v_psb in (32)",
        "'substituting sigma-dot and v_psb(0) = 0 into (30)'; v_psb' = epsilon (epsilon - |sigma|)^-2 sgn(sigma) "
        "sigma-dot.",
        a.check("lyapunov_v4_30_33"),
        "report it; the implementation uses (24) only in the barrier phase (|sigma| <= switch_fraction epsilon "
        "at its start) and guards |sigma| >= epsilon. For m > 1 the derivative of (24) is "
        "epsilon (epsilon - |sigma|)^-2 sigma^T sigma-dot / |sigma|; (32)-(33) for m > 1 are spelled out in item "
        "eq32_m.",
        (VERIFY, "smcgen verify derivation/duffing2.toml"),
    )


def _item_fixed_v(a: Audit) -> AuditItem:
    v = float(a.spec.controller.v)
    bounds = {k: disturbance_bound(a.design, k) for k in a.spec.scenarios}
    worse = [k for k, w in bounds.items() if w > v]
    return AuditItem(
        "bound_v",
        "The known bound v of (13) and the abrupt disturbance of 4.3",
        "Theorem 2 assumes |w(t)| <= v; 4.2 has w = 0.2 sin(1.5 pi t); 4.3 sets w = 7.5 sin(1.5 pi t) on (5, 10).",
        f"max |w| per scenario: {', '.join(f'{k} {_fmt(w)}' for k, w in bounds.items())}; with v = {_fmt(v)} "
        f"the assumption of (16) fails in {', '.join(worse) or 'no scenario'}.",
        "v is the spec's known bound for law 'fixed' only; the adaptive law (21) does not use it.",
        (f"{MODULE} --item bound_v",),
    )


def _item_dt(a: Audit) -> AuditItem:
    dts = sorted({sc.dt for sc in a.spec.scenarios.values()})
    return AuditItem(
        "dt",
        "The sample time is not given",
        "no solver, step size or sample time is stated for section 4.",
        a.check("quasi_sliding_band") + "." + _band_caveat(a),
        f"dt = {', '.join(f'{v:g}' for v in dts)} in the paper spec, with zero-order hold and one RK4 step per "
        "sample (CONTRACT section 3); verify reports the band per scenario and fails where the barrier phase "
        "cannot hold at the scenario's dt.",
        (VERIFY,),
    )


def _item_chaos(a: Audit) -> AuditItem:
    ol = a.open_loop
    cases = [
        ("unforced", "w = 0"),
        ("forced", "w = " + ", ".join(a.spec.scenario().disturbance_text)),
        ("unforced_c0", "w = 0"),
        ("forced_c0", "w = " + ", ".join(a.spec.scenario().disturbance_text)),
    ]
    rows = [
        "| case | horizon | exponents | largest at 1/4, 1/2, 3/4, 1 of the horizon | sum of exponents | "
        "mean tr J | escape time (norm of x >= escape radius) |",
        "|---|---|---|---|---|---|---|",
    ]
    for key, wl in cases:
        r = ol[key]
        conv = ", ".join(f"{lam:.3g}" for _, lam in r.convergence())
        esc = ", ".join(f"{k}: {'bounded' if t is None else f'{t:.4g}'}" for k, t in r.escape_times.items())
        rows.append(
            f"| c = {r.parameters['c']:g}, {wl} | [0, {r.horizon:.4g}] | "
            f"{', '.join(f'{v:.3g}' for v in r.exponents)} | {conv} | {r.exponent_sum:.9f} | "
            f"{r.divergence_mean:.9f} | {esc} |"
        )
    r0, r1 = ol["unforced"], ol["forced"]
    verdicts = "; ".join(
        f"c = {ol[k].parameters['c']:g}, {wl}: {ol[k].verdict()}; {ol[k].escape_summary()}" for k, wl in cases
    )
    c = a.spec.plant.parameters["c"]
    gaps = max(ol[k].trace_gap for k, _ in cases)
    return AuditItem(
        "chaos",
        "Is the plant chaotic from the paper's initial state?",
        "'the plasma torch jerk chaotic system' (34), x1(0) = [0.4, 0.2], x2(0) = 0.2, w = 0.2 sin(1.5 pi t).",
        f"Benettin with the symbolic Jacobian of (34) (u = 0), RK4 at dt = {r0.dt:g} of state and tangent in one "
        f"CasADi mapaccum, Gram-Schmidt every {r0.renorm:g}; exponents averaged while |x| <= {r0.box_radius:g}; "
        f"escape at |x| >= {r0.escape_radius:g}, checked by RK4 at dt/2 and scipy DOP853 at two tolerances. "
        f"The sum of the exponents matches the time-averaged divergence tr J to {gaps:.1e} in every case "
        f"(table). {verdicts}.",
        f"report it: with the spec's c = {float(c):g} the open-loop orbit from x0 is a chaotic transient "
        f"(largest finite-time exponent {r0.largest:.3g} unforced, {r1.largest:.3g} forced; sum of exponents "
        f"= mean tr J = {r0.divergence_mean:.6g}) that escapes to infinity, sooner with the forcing. The "
        "controller is designed for the model, not for its attractor, so the closed-loop results stand; c is "
        "recorded as the open question it is.",
        (f"{MODULE} --item chaos",),
        table="\n".join(rows),
    )


def _item_mu(a: Audit) -> AuditItem:
    c = a.spec.controller
    mu = _num(c.mu, "mu")
    bounds = {k: disturbance_bound(a.design, k) for k in a.spec.scenarios}
    ratio = ", ".join(f"{k} {_fmt(mu / w)}×" if w > 0 else f"{k} (w = 0)" for k, w in bounds.items())
    dts = sorted({sc.dt for sc in a.spec.scenarios.values()})
    step = ", ".join(f"{_fmt(2 * mu * dt)} at dt = {dt:g}" for dt in dts)
    return AuditItem(
        "mu_bound",
        "mu = 150 against the disturbance bounds",
        f"section 4.2 sets mu = {mu:g} by 'trial and error'; the disturbances are |w| <= 0.2 (4.2) and 7.5 "
        "(4.3 (b)); the adaptive gain is to 'estimate the unknown upper bound' of w.",
        f"mu / max |w| per scenario: {ratio}. (16) and (27) need only mu + v-hat > |w|: with mu larger than every "
        "|w| the inequality holds with v-hat = 0, so the adaptive gain (23)-(24) has nothing to estimate for the "
        f"closed loop to reach and stay on sigma = 0; the sampled sign law then switches by 2 mu = {_fmt(2 * mu)} "
        f"each sample in the band, a quasi-sliding step 2 mu dt of {step} against epsilon = "
        f"{_num(c.epsilon, 'epsilon'):g}.",
        "keep the paper's mu for the reproduction; results.md repeats the ablation of the contributions at "
        "mu = eta = 5, below the amplitude of the abrupt disturbance, where the adaptation must do the work, and "
        "the central claim `vhat_estimates_bound` measures v-hat against |w(t)|.",
        (f"{MODULE} --item mu_bound", "smcgen paper -o OUT (results.md, the ablation at mu = 5)"),
    )


def _item_no_chattering(a: Audit) -> AuditItem:
    c = a.spec.controller
    mu, eps = _num(c.mu, "mu"), _num(c.epsilon, "epsilon")
    va0 = _num(c.va0, "va0")
    sc = a.spec.scenario()
    dt = float(sc.dt)
    wmax = disturbance_bound(a.design, sc.name)
    # the reduced loop of one channel: sigma_k+1 = sigma_k + dt (w_k - (vhat + mu) sgn sigma_k), the sampled
    # identity (21) -> sigma-dot of sigma_dot_21 with u held, from |sigma(0)| = 2 x the band
    n = int(round(float(sc.t_final) / dt))
    band = (va0 + mu + wmax) * dt
    t_sym = sp.Symbol("t", real=True)
    w_of = sp.lambdify([t_sym], sc.disturbance[0].xreplace(a.spec.plant.parameter_values))
    tk = np.arange(n) * dt
    wk = np.broadcast_to(np.asarray(w_of(tk), float), tk.shape)
    sig, changes, prev = 2 * band, 0, 1.0
    for k in range(n):
        sg = 1.0 if sig > 0 else -1.0
        if k and sg != prev:
            changes += 1
        prev = sg
        sig += dt * (float(wk[k]) - (va0 + mu) * sg)
    w_text = ", ".join(sc.disturbance_text)
    return AuditItem(
        "no_chattering",
        "'there is no chattering in the proposed control input' (4.2)",
        "4.2, on Figure 6: 'Moreover, there is no chattering in the proposed control input.'",
        f"(21) applies (v-hat + mu) sgn(sigma) with a sign function; a sampled loop holds it over each sample, so "
        f"sigma moves by about (v-hat + mu) dt = {_fmt((va0 + mu) * dt)} per sample and, once |sigma| < "
        f"(v-hat + mu + |w|) dt = {_fmt(band)}, the sign alternates: u jumps by 2(v-hat + mu) >= {_fmt(2 * mu)} "
        f"every sample. The reduced recurrence sigma_k+1 = sigma_k + dt (w_k - (v_a(0) + mu) sgn sigma_k) with "
        f"the first channel of w = {w_text} (scenario {sc.name}) changes sign at {changes} of its {n - 1} sample steps "
        f"({changes / max(1, n - 1):.1%}); the full closed loop is measured by the claim `fig6_no_chattering` "
        f"(results.md). Epsilon = {eps:g} bounds |sigma|, not the switching of u.",
        "report it as false for the sampled sign law; the boundary-layer functions sat / tanh with delta above "
        "(v-hat + mu) dt / 2, and the implicit (backward-Euler) switching of CONTRACT 5.11, remove the sampling "
        "chattering (docs/chattering.md); the claim's verdict lists `switching` as what flips it.",
        (f"{MODULE} --item no_chattering", "smcgen paper -o OUT (claims.json: fig6_no_chattering)"),
    )


def _item_eq32_m(a: Audit) -> AuditItem:
    """(32)-(33) for m > 1: the derivative of (24) and the sign terms, symbolic (m = 2) and sampled (m = 2, 3)."""
    eps_s = sp.Symbol("epsilon", positive=True)
    m2 = 2
    sg = sp.Matrix(sp.symbols(f"sigma_1:{m2 + 1}", real=True))
    sd = sp.Matrix(sp.symbols(f"sigmadot_1:{m2 + 1}", real=True))
    tt = sp.Symbol("t", real=True)
    path = sg + tt * sd  # sigma(t) through sigma with velocity sigma-dot at t = 0
    norm = sp.sqrt((path.T * path)[0])
    vpsb = norm / (eps_s - norm)
    chain = sp.diff(vpsb, tt).subs(tt, 0)
    n0 = sp.sqrt((sg.T * sg)[0])
    claimed = eps_s / (eps_s - n0) ** 2 * (sg.T * sd)[0] / n0
    identity = sp.simplify(chain - claimed) == 0
    rng = np.random.default_rng(26)
    eps = _num(a.spec.controller.epsilon, "epsilon")
    mu = _num(a.spec.controller.mu, "mu")
    counts = {}
    for m in (2, 3):
        ok = total = 0
        for _ in range(300):
            sig = rng.normal(size=m)
            sig *= rng.uniform(0.01, 0.99) * eps / np.linalg.norm(sig)
            w = rng.normal(size=m)
            w *= rng.uniform(0.0, 7.5) / np.linalg.norm(w)
            ns = float(np.linalg.norm(sig))
            v = ns / (eps - ns)
            sdot = w - (v + mu) * np.sign(sig)  # (21) componentwise: sigma-dot = w - (v_psb + mu) sgn(sigma)
            vdot = eps / (eps - ns) ** 2 * float(sig @ sdot) / ns
            V4dot = float(sig @ sdot) + v * vdot  # (30) with v_psb(0) = 0
            bound = (
                -eps / (eps - ns) ** 2 * v * ((v + mu) - float(np.linalg.norm(w)))
                - ((v + mu) - float(np.linalg.norm(w))) * ns
            )
            total += 1
            ok += V4dot <= bound + 1e-9 * (1 + abs(bound))
        counts[m] = (ok, total)
    sampled = "; ".join(f"m = {m}: {ok} of {n}" for m, (ok, n) in counts.items())
    return AuditItem(
        "eq32_m",
        "(32)-(33) for m > 1, spelled out",
        "(32) writes v_psb' = epsilon (epsilon - |sigma|)^-2 sgn(sigma) sigma-dot and multiplies sgn(sigma) by "
        "sgn(sigma) as if it were 1, which holds for m = 1 only; the paper's plant has m = 1.",
        "For sigma in R^m with |sigma| the Euclidean norm: (a) v_psb = |sigma|/(epsilon - |sigma|) has "
        "v_psb' = epsilon (epsilon - |sigma|)^-2 sigma^T sigma-dot / |sigma| (SymPy, m = 2, along an arbitrary "
        f"sigma-dot: {'identical' if identity else 'NOT identical'}); (b) with (21) read componentwise, "
        "sigma-dot = w - (v_psb + mu) sgn(sigma), and sigma^T sgn(sigma) = |sigma|_1 >= |sigma|, so "
        "sigma^T sigma-dot <= -((v_psb + mu) - |w|) |sigma| and sigma^T sigma-dot / |sigma| <= -((v_psb + mu) - "
        "|w|); (c) hence V4' = sigma^T sigma-dot + v_psb v_psb' <= -((v_psb + mu) - |w|)(|sigma| + epsilon "
        "(epsilon - |sigma|)^-2 v_psb), the m > 1 form of the last line of (32), with |w| the Euclidean norm of w "
        "(the bound of section 2) in place of the scalar |w| and no product sgn(sigma) sgn(sigma). On random "
        f"samples (|sigma| < epsilon = {eps:g}, |w| <= 7.5, mu = {mu:g}) V4' is below that bound on {sampled}. "
        "(33) follows as for m = 1 where v_psb + mu > |w|.",
        "the generated code uses |sigma| (Euclidean) in (24) and sgn componentwise in (21) for every m; the "
        "m = 2 plant derivation/duffing2.toml is verified with the same checks.",
        (f"{MODULE} --item eq32_m", "smcgen verify derivation/duffing2.toml"),
    )


def _item_assumption1(a: Audit) -> AuditItem:
    from smcgen import solve_3

    d = a.design
    pv = d.spec.plant.parameter_values
    A11 = np.array(d.rf.A11.subs(pv), float)
    A12 = np.array(d.rf.A12.subs(pv), float)
    F = np.array(a.spec.controller.F, float)
    r = A11.shape[0]
    ctrb = np.hstack([np.linalg.matrix_power(A11, k) @ A12 for k in range(r)])
    rank = int(np.linalg.matrix_rank(ctrb))
    eig = np.linalg.eigvals(A11 - A12 @ F)
    Fbad = -F
    eig_bad = np.linalg.eigvals(A11 - A12 @ Fbad)
    Acl = A11 - A12 @ Fbad
    Q = np.eye(r)
    Pbad = solve_3(Acl, Q)  # the one solver of (3): NaN where (3) has no unique solution
    if np.all(np.isfinite(Pbad)):
        pe = np.linalg.eigvalsh(Pbad)
        bad = f"P has eigenvalues {', '.join(_fmt(float(v)) for v in pe)} (not positive definite)"
    else:
        bad = "(3) has no unique solution (two eigenvalues of A11 - A12 F sum to zero)"
    return AuditItem(
        "assumption1",
        "Assumption 1 needs A11 - A12 F Hurwitz, not only (A11, A12) controllable",
        "'The pair (A11, A12) is assumed completely controllable; hence, for any specified symmetric positive "
        "definite matrix Q, there exists a unique symmetric positive definite matrix P with (3)'.",
        f"controllability (rank [A12, A11 A12, ...] = {rank} of {r}) only says that some F makes A11 - A12 F "
        "Hurwitz; (3) has a positive definite solution for every Q > 0 exactly when A11 - A12 F is Hurwitz "
        f"(Lyapunov). The spec's F = {F.tolist()} gives eig(A11 - A12 F) = "
        f"{', '.join(f'{complex(v):.4g}' for v in eig)} (Hurwitz). The same controllable pair with F = "
        f"{Fbad.tolist()} gives eig = {', '.join(f'{complex(v):.4g}' for v in eig_bad)}, and (3) with Q = I: "
        f"{bad}. So the 'hence' is false as stated; the assumption must read: F is chosen with A11 - A12 F Hurwitz.",
        "verify checks both: assumption_1_controllable and closed_loop_hurwitz (an assumption check: the design "
        "is refused where it fails), and p_solves_3 checks P > 0.",
        (VERIFY, f"{MODULE} --item assumption1"),
    )


ITEMS: dict[str, Callable[[Audit], AuditItem]] = {
    "P": _item_P,
    "f_shape": _item_f,
    "phi_vector": _item_phi,
    "c_and_ab": _item_c,
    "fraktur": _item_fraktur,
    "tbar": _item_tbar,
    "eq20": _item_eq20,
    "noise": _item_noise,
    "eq9": _item_eq9,
    "eq11": _item_eq11,
    "eq28": _item_eq28,
    "kappa": _item_kappa,
    "eq31": _item_eq31,
    "vpsb0": _item_vpsb0,
    "bound_v": _item_fixed_v,
    "dt": _item_dt,
    "chaos": _item_chaos,
    "assumption1": _item_assumption1,
    "mu_bound": _item_mu,
    "no_chattering": _item_no_chattering,
    "eq32_m": _item_eq32_m,
}


def build_audit(
    spec_path: str | Path | None = None,
    keys: Sequence[str] | None = None,
    *,
    design: Design | None = None,
    checks: Sequence[Check] | None = None,
) -> list[AuditItem]:
    """Compute the audit items (all, or ``keys``) for the spec at ``spec_path`` (None: the packaged paper spec).

    ``design`` and ``checks``, where the caller has them already (``smcgen paper``), are
    ``derive(spec)`` and ``run_checks(design)`` of that spec and are not computed again.
    """
    keys = list(ITEMS) if keys is None else list(keys)
    unknown = [k for k in keys if k not in ITEMS]
    if unknown:
        raise KeyError(f"audit: unknown item {unknown[0]!r}; expected one of {list(ITEMS)}")
    a = Audit(spec_path, design=design, checks=checks)
    return [ITEMS[k](a) for k in keys]


def render(items: Sequence[AuditItem]) -> str:
    """The Markdown of ``docs/paper_audit.md``."""
    head = (
        "# Audit of the paper\n\n"
        f"Generated by `{MODULE}` from `{PAPER_SPEC.as_posix()}`; do not edit by hand "
        "(`tests/test_audit.py` checks that this file is current). Each item: what the paper says, what "
        "smcgen computes (every number below is computed by the generator), the decision taken, and a "
        "command that reproduces the evidence. What each verification check proves is in "
        "`docs/verification.md`.\n\n"
    )
    index = "".join(f"{i}. [{it.title}](#{i}-{_anchor(it)})\n" for i, it in enumerate(items, 1))
    body = "\n".join(it.markdown(i) for i, it in enumerate(items, 1))
    return head + index + "\n" + body


def _anchor(it: AuditItem) -> str:
    text = f"{it.title} ({it.key})".lower()
    return "".join(ch if ch.isalnum() or ch in "- _" else "" for ch in text).replace(" ", "-")


def write_audit(
    path: str | Path,
    spec_path: str | Path | None = None,
    *,
    design: Design | None = None,
    checks: Sequence[Check] | None = None,
) -> Path:
    """Compute the audit of the spec at ``spec_path`` (None: the packaged paper spec), write it to ``path``
    (atomically) and return ``path``; ``design`` and ``checks`` as in :func:`build_audit`."""
    path = Path(path)
    _write(path, render(build_audit(spec_path, design=design, checks=checks)))
    return path


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m smcgen.apps.paper.audit``: write, check or print the audit (paths relative to the current folder)."""
    p = argparse.ArgumentParser(prog=MODULE, description="Generate docs/paper_audit.md.")
    p.add_argument("-o", dest="out", default=str(DEFAULT_OUT), help=f"output file (default {DEFAULT_OUT.as_posix()})")
    p.add_argument("--spec", default=None, help="the spec (default: the paper spec shipped with smcgen)")
    p.add_argument("--item", metavar="KEY", help=f"print one item: {', '.join(ITEMS)}")
    p.add_argument("--check", action="store_true", help="exit 1 if the output file is not current")
    args = p.parse_args(argv)
    try:
        if args.item:
            print(build_audit(args.spec, [args.item])[0].markdown(1))
            return 0
        text = render(build_audit(args.spec))
        out = Path(args.out)
        if args.check:
            current = out.read_text() if out.exists() else None
            if current != text:
                print(f"{out} is not current: run {MODULE}", file=sys.stderr)
                return 1
            print(f"{out} is current")
            return 0
        _write(out, text)
        print(f"audit: {out}")
        return 0
    except (SmcgenError, KeyError) as exc:
        print(f"{MODULE.removeprefix('python -m ')}: error: {exc}", file=sys.stderr)
        return 2


def _write(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, text.encode())


if __name__ == "__main__":
    sys.exit(main())
