"""Issue 26 items 1-4 of the paper app: the claims of the abstract, section 3 and the conclusion, the cut-offs
and metrics of the verdicts as conditions with the value at which each verdict flips, like with like, and
[1] at matched closed-loop bandwidth and matched effort.

The machinery is tested on made-up metrics (no simulation); the paper's own claims.json is read from the one
``smcgen paper`` run the session already makes (the ``paper_out`` fixture of tests/test_paper.py).
"""

from __future__ import annotations

import json
import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from smcgen.apps.paper.claims import (
    CLAIMS,
    CRITERIA,
    Context,
    conditions,
    criterion_conditions,
    evaluate,
    flip_value,
    matched_bandwidth,
)
from smcgen.apps.paper.study import _disturbance_metrics
from test_paper import paper_out  # noqa: F401  (the session's one paper run)

BY_ID = {c.id: c for c in CLAIMS}
NEW = (
    "vhat_estimates_bound",
    "robust_to_disturbance_change",
    "thm1_exponential_analytic",
    "thm1_exponential_simulated",
    "thm3_reaches_epsilon",
    "eq20_finite_time",
    "sec33_barrier_improves",
)


def _ctx(**kw: Any) -> Context:
    """The paper's numbers (P solves (3) with Q = I for F = [5, 5])."""
    base: dict[str, Any] = dict(
        epsilon=0.3,
        omega=0.1,
        mu=150.0,
        dt=1e-3,
        t_final=20.0,
        steps=20000,
        exponent=(5, 3),
        F=np.array([[5.0, 5.0]]),
        gamma=np.array([0.1]),
        P=np.array([[1.1, 0.1], [0.1, 0.12]]),
        A11=np.array([[0.0, 1.0], [0.0, 0.0]]),
        A12=np.array([[0.0], [1.0]]),
        Q=np.eye(2),
        noise_std=0.1,
        noise_power=1e-4,
        noise_sample_time=0.01,
        noise_seed=1,
        true_bound={"nominal": 0.2, "noise": 0.2, "abrupt": 7.5, "noise_abrupt": 7.5},
        low_gain=5.0,
        deltas=(0.05,),
        window=(5.0, 10.0),
        source="test",
        backend="vm",
        controller={"mu": 150, "reference": {"G": [[1, 1]], "beta": 1, "eta": 150}, "switch_fraction": 0.5},
        plant_parameters={"a": 5.0, "b": 3.0, "c": 0.1},
        x0=(0.4, 0.2, 0.2),
        v_max=1500.0,
    )
    base.update(kw)
    return Context(**base)


def _metrics(**kw: Any) -> dict[str, Any]:
    m: dict[str, Any] = dict(
        status="ok",
        dt=1e-3,
        vhat_cover_fraction=1.0,
        vhat_cover_fraction_window=1.0,
        vhat_mean_over_w_window=1.5,
        estimate_from=0.021,
        w_peak_in_window=0.2,
        vhat_peak_in_window=0.5,
        x1_peak_in_window=0.005,
        residual_x1=0.004,
        v1_rate=2.0,
        v1_decay_from=0.022,
    )
    m.update(kw)
    return m


def _lookup(table: dict[tuple[str, str], dict[str, Any]]):
    def look(scenario: str, law: str, **overrides: Any) -> dict[str, Any]:
        return table[(scenario, law)]

    return look


def test_the_central_claim_is_measured_against_the_disturbance_and_flips_at_the_coverage():
    claim = BY_ID["vhat_estimates_bound"]
    c = _ctx()
    good = _lookup({("nominal", "adaptive"): _metrics(), ("abrupt", "adaptive"): _metrics()})
    ok, ev = claim.test(good, c)
    assert ok and "v̂ ≥ |w(t)|" in ev
    low = _metrics(vhat_cover_fraction=0.757, vhat_cover_fraction_window=0.031, w_peak_in_window=7.5)
    bad = _lookup({("nominal", "adaptive"): _metrics(), ("abrupt", "adaptive"): low})
    ok, ev = claim.test(bad, c)
    assert not ok and "75.7%" in ev and "3.1%" in ev
    # the cut-off is a condition: the verdict flips where the coverage cut-off passes the measured coverage
    assert flip_value(claim, bad, c, "cover") == pytest.approx(0.757, abs=1e-6)
    assert flip_value(claim, good, c, "cover") is None  # covers everywhere: no cut-off in [0, 1] fails it


def test_every_numeric_cutoff_flips_where_the_measured_number_crosses_it():
    c = _ctx()
    nom = _metrics(vhat_peak_in_window=0.512)
    ab = _metrics(vhat_peak_in_window=1.106)
    look = _lookup({("nominal", "adaptive"): nom, ("abrupt", "adaptive"): ab})
    assert flip_value(BY_ID["fig5_insensitive"], look, c, "insensitive") == pytest.approx(1.106 / 0.512, rel=1e-9)
    chat = _lookup({("nominal", "adaptive"): _metrics(u_sign_change_fraction=0.25, control_total_variation=1.0,
                                                      peak_abs_u=1.0)})  # fmt: skip
    assert flip_value(BY_ID["fig6_no_chattering"], chat, c, "chatter_fraction") == pytest.approx(0.25, rel=1e-9)
    # the tie margin of a comparison: a settling time 21 % shorter wins up to a margin of 0.21
    p, r = _metrics(settling_time=3.946, iae=3.04), _metrics(settling_time=4.998, iae=3.27)
    fast = _lookup({("nominal", "adaptive"): p, ("nominal", "reference"): r})
    assert flip_value(BY_ID["fig2_faster"], fast, c, "margin") == pytest.approx(1 - 3.946 / 4.998, rel=1e-6)


def test_cutoffs_and_metrics_are_conditions_of_exactly_the_claims_that_read_them(monkeypatch):
    from smcgen.apps.paper import claims as cl

    c = _ctx()
    conds = criterion_conditions(c)
    names = {x.choice for x in conds}
    assert {"threshold.margin", "threshold.insensitive", "threshold.cover", "metric.fig2_fast", "metric.fig4"} <= names
    assert all(x.criteria and not x.overrides for x in conds)
    spec_rows = [x for x in conds if x.spec]
    assert {x.choice for x in spec_rows} == names  # one spec row per criterion
    p = _metrics(settling_time=3.946, iae=3.04, reach_time=0.02, residual_x1=0.004)
    r = _metrics(settling_time=4.998, iae=3.27, reach_time=0.006, residual_x1=0.006)
    look = _lookup({("nominal", "adaptive"): p, ("nominal", "reference"): r})
    only = [x for x in conds if x.choice in ("threshold.margin", "metric.fig2_fast", "threshold.insensitive")]
    monkeypatch.setattr(cl, "CLAIMS", (BY_ID["fig2_faster"],))  # the others read runs this table lacks
    (v,) = evaluate(look, c, only).verdicts
    rows = {(cond.choice, str(cond.value)): (ok, ev) for cond, ok, ev in v.conditions}
    assert ("threshold.insensitive", "1.5") not in rows  # fig2_faster does not read it
    assert rows[("metric.fig2_fast", "reach_time")][0] is False  # σ reaches ε sooner for [1]
    assert rows[("metric.fig2_fast", "iae")][0] is True
    assert "the verdict flips at tie margin" in rows[("threshold.margin", "0.01")][1]
    assert v.verdict == "depends" and "metric.fig2_fast" in v.depends_on()
    assert "the verdict flips at tie margin of a comparison = 0.21" in v.evidence


def test_matched_bandwidth_places_the_zero_dynamics_pole_of_1_at_the_slowest_pole_of_8():
    c = _ctx()
    G, pole_p, pole_r = matched_bandwidth(c)
    A = c.A11 - c.A12 @ c.F - c.A12 @ np.diag(c.gamma) @ c.A12.T @ c.P
    slow = max(np.linalg.eigvals(A), key=lambda z: z.real)
    assert pole_p == pytest.approx(slow.real, rel=1e-12) and pole_p < 0
    assert G == [[pytest.approx(-slow.real, rel=1e-3), 1.0]] and pole_r == pytest.approx(pole_p, rel=1e-3)
    conds = conditions(c)
    bw = [x for x in conds if x.choice == "reference.G" and "matched bandwidth" in x.label]
    assert len(bw) == 1 and bw[0].laws == ("reference",) and dict(bw[0].overrides)["reference.G"] == ((G[0][0], 1.0),)


def test_theorem_1_analytic_part_holds_for_a_hurwitz_design_and_fails_for_a_non_hurwitz_one():
    claim = BY_ID["thm1_exponential_analytic"]
    ok, ev = claim.test(_lookup({}), _ctx())
    assert ok and "ρ = λmin(Q)/λmax(P) = 0.9008" in ev
    # F = [-5, -5]: (A11, A12) is still controllable, but A11 - A12 F is not Hurwitz and P of (3) is indefinite
    bad = _ctx(F=np.array([[-5.0, -5.0]]), P=np.array([[-0.0901, 0.0], [0.0, 0.9101]]))
    ok, ev = claim.test(_lookup({}), replace_criteria(bad, Q=[[1.0, 0.0], [0.0, 1.0]]))
    assert not ok and "NOT positive definite" in ev


def replace_criteria(c: Context, **kw: Any) -> Context:
    from dataclasses import replace

    return replace(c, criteria={**c.criteria, **kw})


def test_sigma_against_sigma_r_compares_ratios_to_their_own_initial_values():
    claim = BY_ID["fig9b_sigma_abrupt"]
    c = _ctx()
    # |σ| 0.1 of |σ(0)| 3.2 against |σ_r| 0.064 of |σ_r(0)| 0.82: in absolute units [1] wins, relatively it loses
    p = _metrics(residual_sigma=0.1, sigma0=3.2)
    r = _metrics(residual_sigma=0.064, sigma0=0.82)
    ok, ev = claim.test(_lookup({("abrupt", "adaptive"): p, ("abrupt", "reference"): r}), c)
    assert ok and "different units" in ev


def test_disturbance_metrics_cover_and_v1_rate_on_a_known_signal():
    t = np.arange(1000) * 0.01
    w = 0.5 * np.sin(t)[:, None]
    vhat = np.where(t < 5, 1.0, 0.25)  # covers |w| <= 0.5 before 5 s, then only where |w| <= 0.25
    x = np.zeros((t.size, 3))
    x[:, 0] = np.exp(-t)  # V1 = P11 e^(-2t): rate 2
    res = SimpleNamespace(
        t=t, vhat=vhat, switched=(t >= 0.1).astype(float), sigma=np.ones((t.size, 1)), x=x, status="ok"
    )
    m = _disturbance_metrics(res, lambda tt: 0.5 * np.sin(tt)[:, None], np.eye(2), 0.1)
    after = t >= 0.1
    expect = float(np.mean((vhat >= np.abs(w[:, 0]))[after]))
    assert m["estimate_from"] == pytest.approx(0.1) and m["vhat_cover_fraction"] == pytest.approx(expect)
    assert m["w_peak"] == pytest.approx(0.5, rel=1e-3)
    assert m["v1_rate"] == pytest.approx(2.0, rel=1e-6)


# -- the paper's own claims.json ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def claims(paper_out):  # noqa: F811
    out, res, _ = paper_out
    assert res.returncode == 0, res.stderr
    return {c["id"]: c for c in json.loads((out / "claims.json").read_text())["claims"]}


def test_claims_json_has_the_central_claim_and_the_others_of_item_1(claims, paper_out):  # noqa: F811
    assert set(NEW) <= set(claims)
    runs = {r["key"]: r["metrics"] for r in json.loads((paper_out[0] / "runs.json").read_text())["runs"]}
    cover = [runs[f"{s}/adaptive"]["vhat_cover_fraction"] for s in ("nominal", "abrupt")]
    central = claims["vhat_estimates_bound"]
    assert central["baseline_verdict"] == ("holds" if min(cover) >= CRITERIA["cover"].value else "fails")
    spec_row = next(x for x in central["conditions"] if x["choice"] == "threshold.cover" and
                    x["evidence"].startswith("the spec's choice"))  # fmt: skip
    if min(cover) < 1:
        assert f"flips at coverage cut-off (share of samples with v̂ ≥ |w|) = {min(cover):.4g}" in spec_row["evidence"]
    assert claims["eq20_finite_time"]["verdict"] == "fails"  # the analytic part, a/b > 1


def test_every_threshold_based_verdict_lists_its_threshold_with_the_flip_value(claims):
    reads = {
        "fig5_insensitive": "threshold.insensitive",
        "fig6_no_chattering": "threshold.chatter_fraction",
        "fig2_faster": "threshold.margin",
        "fig2_x1_converges": "threshold.converge_fraction",
        "thm2_reaching_bound": "threshold.reach_lag",
        "vhat_estimates_bound": "threshold.cover",
        "robust_to_disturbance_change": "threshold.robust_ratio",
        "thm1_exponential_simulated": "threshold.rate_fraction",
        "fig4_sigma_faster": "metric.fig4",
    }
    for cid, choice in reads.items():
        rows = [x for x in claims[cid]["conditions"] if x["choice"] == choice]
        assert len(rows) >= 2, (cid, choice)
        if choice.startswith("threshold."):
            assert all("flips at" in x["evidence"] or "does not flip" in x["evidence"] for x in rows), cid
    for c in claims.values():  # a cut-off changes no run: its evidence says so
        for x in c["conditions"]:
            if x["choice"].startswith(("threshold.", "metric.")) and not x["evidence"].startswith("the spec's"):
                assert "no run changes" in x["evidence"], (c["id"], x["choice"])


def test_fig2_claims_carry_the_matched_bandwidth_and_matched_effort_conditions(claims):
    for cid in ("fig2_faster", "fig2_more_accurate"):
        conds = claims[cid]["conditions"]
        bw = [x for x in conds if x["choice"] == "reference.G" and "matched bandwidth" in x["evidence"]]
        assert len(bw) == 1, cid
        g1 = bw[0]["value"][0][0]
        assert 1.0 < g1 < 2.0 and math.isfinite(g1)  # the slowest pole of (8) is about -1.38 for F = [5, 5]
        etas = [x["evidence"] for x in conds if x["choice"] == "reference.eta"]
        for what in ("energy", "peak |u|", "TV(u)"):
            assert any(f"(matched {what})" in ev for ev in etas), (cid, what)


def test_results_md_has_the_fair_comparison_under_each_baseline(paper_out):  # noqa: F811
    text = (paper_out[0] / "results.md").read_text()
    assert "matched bandwidth" in text and "matched TV(u)" in text
    assert "Fig. 2 claims with it as [1]" in text
    assert "plant sub-steps not yet evaluated" not in text


def test_fig4_compares_times_each_from_its_own_initial_value_never_a_rate_in_one_surfaces_units():
    claim = BY_ID["fig4_sigma_faster"]
    p = _metrics(sigma_zero_time=0.0213, sigma_tenth_time=0.019, reach_time=0.02, sigma0=3.2)
    r = _metrics(sigma_zero_time=0.0075, sigma_tenth_time=0.03, reach_time=0.006, sigma0=0.82)
    look = _lookup({("nominal", "adaptive"): p, ("nominal", "reference"): r})
    ok, ev = claim.test(look, _ctx())
    assert not ok and "per s" not in ev  # no mean rate in each surface's own units
    ok, _ = claim.test(look, replace_criteria(_ctx(), **{"metric.fig4": "time_to_tenth"}))
    assert ok
    assert set(CRITERIA["metric.fig4"].sensible) == {"time_to_tenth", "time_to_epsilon"}
