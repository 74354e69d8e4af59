"""Section 4 of the paper: the claims that should hold, the reference method of [1], `smcgen paper`.

Claims are checked on the closed loop (through `simulate` and the metrics of
`smcgen.core.metrics`), not on pictures; the reference law's derivation is checked
symbolically; the command is run once end to end.
"""

from __future__ import annotations

import csv
import fcntl
import hashlib
import itertools
import json
import re
import subprocess
import sys
import tempfile
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from conftest import HAS_CC, PAPER_SPEC, ROOT, needs_cc
from smcgen.apps.paper.figures import FIGURES, minmax_decimate
from smcgen.apps.paper.runner import ABRUPT_WINDOW, TRUE_BOUND, _artifacts, packaged_spec
from smcgen.artifacts.cache import cache_dir
from smcgen.core.metrics import SETTLING_FRACTION, run_metrics, settling_time, sign_changes
from smcgen.derivation.design import derive, switching_function
from smcgen.engines.simulator import band_limited_noise, simulate
from smcgen.model.spec import load_spec

SPECS = Path(__file__).resolve().parent / "specs"


# -- the reference method of [1]: sigma_r' has the form of the issue --------------------------------


def _sigma_r_dot_residual(design) -> list[sp.Expr]:
    """sigma_r' along the spec's ODEs under the reference u, minus p/(q beta)|zeta'|^(p/q-1)(-(k+eta) sw + G A12 w).

    Evaluated on every orthant of zeta' (where sgn zeta' is constant) through the change of
    variables x2 = (G A12)^-1 (Z - G A11 x1), Z = zeta' with a fixed sign: then sgn and |.|
    evaluate, and the residual must simplify to 0 identically in x1, Z, beta, eta, k, w and
    the switching function's value.
    """
    spec, rf, law = design.spec, design.rf, design.laws["reference"]
    plant = spec.plant
    m = plant.m
    p, q = spec.controller.tables["reference"].exponent
    e = sp.Rational(p, q)
    G = design.sym["reference.G"]
    beta, eta, k = design.sym["reference.beta"], design.sym["reference.eta"], law["state"][0]
    kind, delta = design.sym["switching"], design.sym["boundary_layer"]
    sigma, u = law["sigma"], law["u"]
    S = sp.Matrix(m, 1, lambda i, _j: sp.Symbol(f"S_{i}", real=True))  # the switching function's value
    sw = sigma.applyfunc(lambda z: switching_function(z, kind, delta))
    # the law wraps sw in the implicit branch (switching code 3, CONTRACT 5.11): the value S stands for either
    wrapped = {a: S[i] for a in u.atoms(sp.Piecewise) for i in range(m) if a.args[0][0] == sw[i]}
    u = u.xreplace(wrapped).xreplace({sw[i]: S[i] for i in range(m)})
    assert not u.has(sp.Piecewise), "the reference u uses the switching function of sigma_r"
    x, w = sp.Matrix(plant.x), sp.Matrix(plant.w)
    # along the spec's ODEs, not the regular form
    xdot = sp.Matrix(plant.dynamics).xreplace(dict(zip(plant.u, u, strict=True)))
    sdot = sigma.jacobian(x) * xdot
    zd = law["zeta_dot"]
    GA12w = G * rf.A12 * w
    claim = sp.Matrix([e / beta * sp.Abs(zd[i]) ** (e - 1) * (-(k + eta) * S[i] + GA12w[i]) for i in range(m)])
    # exact numbers for the plant parameters and G; every gain stays a symbol
    nums = {s: v for s, v in design.values.items() if s in set(G) or s in plant.parameter_values}
    residual = (sdot - claim).xreplace(nums)
    GA12, GA11 = (G * rf.A12).xreplace(nums), (G * rf.A11).xreplace(nums)
    out = []
    for signs in itertools.product((1, -1), repeat=m):
        Z = sp.Matrix([sg * sp.Symbol(f"Z_{i}", positive=True) for i, sg in enumerate(signs)])
        x2 = GA12.inv() * (Z - GA11 * rf.x1)
        sub = {rf.x2[i]: x2[i] for i in range(m)}
        assert sp.expand(zd.xreplace(nums).xreplace(sub) - Z) == sp.zeros(m, 1)
        for r in residual.xreplace(sub):
            out.append(sp.simplify(sp.expand(r)))
    return out


@pytest.mark.parametrize("spec_path", [PAPER_SPEC, SPECS / "coupled4.toml"], ids=["plasma_torch", "coupled4"])
def test_reference_sigma_r_dot_has_the_stated_form(spec_path):
    residuals = _sigma_r_dot_residual(derive(load_spec(spec_path)))
    assert residuals and all(r == 0 for r in residuals), residuals


def test_reference_sigma_r_dot_check_can_fail(paper_design):
    """The same check on a law with a wrong equivalent term does not vanish."""
    law = dict(paper_design.laws["reference"])
    beta = paper_design.sym["reference.beta"]
    law["u"] = law["u"] + sp.Matrix([beta / 7])  # the extra input appears in sigma_r'

    class Broken:
        def __getattr__(self, name):
            return getattr(paper_design, name)

    broken = Broken()
    broken.laws = {"reference": law}
    assert any(r != 0 for r in _sigma_r_dot_residual(broken))


# -- the closed loop of section 4 --------------------------------------------------------------------


@pytest.fixture(scope="module")
def runs(paper_artifacts):
    out = {}
    for scen in ("nominal", "abrupt"):
        for law in ("adaptive", "reference"):
            out[scen, law] = simulate(paper_artifacts, scen, law)
        out[scen, "fixed"] = simulate(paper_artifacts, scen, "fixed", overrides={"v": TRUE_BOUND[scen]})
    return out


@needs_cc
@pytest.mark.parametrize("scen", ["nominal", "abrupt"])
@pytest.mark.parametrize("law", ["adaptive", "reference", "fixed"])
def test_x1_converges_and_z_stays_in_the_sampling_band(runs, scen, law):
    res = runs[scen, law]
    met = run_metrics(res)
    assert res.ok
    band = SETTLING_FRACTION * np.linalg.norm(res.x[0, :2])
    assert met["residual_x1"] < band  # x, y in the 2 % band over the last 5 s
    assert met["settling_time"] is not None and met["settling_time"] < 10.0
    # z: a bounded sampling oscillation of the order of the switching step (mu + vhat) dt, not growth.
    # (13)/(21) give sigma' = -(vhat + mu) sgn sigma + w: a period-2 orbit, |z| about half a step;
    # [1]'s loop (sigma_r' scaled by |zeta'|^(2/3)) settles into longer orbits, up to about two steps.
    step = (150.0 + float(np.max(res.vhat)) + TRUE_BOUND[scen]) * res.dt
    assert met["residual_x2"] < (1.5 if law != "reference" else 3.0) * step


@needs_cc
@pytest.mark.parametrize("scen", ["nominal", "abrupt"])
def test_guard_never_engages_and_sigma_stays_below_epsilon_after_switch(runs, scen):
    res = runs[scen, "adaptive"]
    s = res.summary()
    assert s["switch_time"] is not None and s["switch_time"] < 0.1
    assert s["guard_events"] == 0 and s["guard_episodes"] == 0
    after = np.abs(res.sigma[res.t >= s["switch_time"], 0])
    assert after.max() == pytest.approx(s["max_abs_sigma_after_switch"])
    assert after.max() < res.epsilon
    assert np.all(res.mode[res.t > s["switch_time"]] == 1.0)  # it never leaves the barrier phase


@needs_cc
def test_reference_method_converges_and_its_gain_only_grows(runs):
    res = runs["nominal", "reference"]
    met = run_metrics(res)
    assert met["reach_time"] is not None and met["reach_time"] < 0.1
    assert met["residual_sigma"] < res.epsilon
    assert np.all(np.diff(res.vhat) >= 0) and res.vhat[-1] > res.vhat[0]  # k' = rate |sigma_r|
    # it records zeta = x + y (G = [1 1]) as its s
    np.testing.assert_allclose(res.s[:, 0], res.x[:, 0] + res.x[:, 1], rtol=0, atol=1e-12)


@needs_cc
def test_noise_of_43a_has_the_stated_variance_and_enters_the_measurement(paper_artifacts):
    art = paper_artifacts
    scen = art.scenario("noise")
    nz_spec = scen["noise"]
    N = round(scen["t_final"] / scen["dt"])
    nz = band_limited_noise(N, art.n, scen["dt"], nz_spec["power"], nz_spec["sample_time"], nz_spec["seed"])
    r = round(nz_spec["sample_time"] / scen["dt"])
    draws = nz[::r]
    assert r == 10 and np.all(nz.reshape(-1, r, art.n) == draws[:, None, :])  # held for one sample_time
    var = 1e-4 / 0.01  # power / sample_time of 4.3, on every state
    # 2000 draws per state: the sample variance is within 4 standard errors (sqrt(2/2000))
    assert np.all(np.abs(draws.var(axis=0) / var - 1) < 4 * np.sqrt(2 / len(draws)))
    assert np.all(np.abs(draws.mean(axis=0)) < 4 * np.sqrt(var / len(draws)))
    # the simulator's controller saw exactly x_k + n_k: s of law "fixed" is a function of y_k only
    res = simulate(art, "noise", "fixed", overrides={"v": TRUE_BOUND["noise"]})
    ctrl = art.controller("fixed")
    p = art.parameter_vector({"v": TRUE_BOUND["noise"]}, x0=np.asarray(scen["x0"], float))
    xc = np.zeros((3, N))
    _u, _xc, log = ctrl.map(N)((res.x + nz).T, xc, np.tile(p[:, None], (1, N)), scen["dt"])
    np.testing.assert_allclose(np.asarray(log)[1], res.s[:, 0], rtol=1e-12, atol=1e-12)
    _u, _xc, log0 = ctrl.map(N)(res.x.T, xc, np.tile(p[:, None], (1, N)), scen["dt"])
    assert np.abs(np.asarray(log0)[1] - res.s[:, 0]).max() > 0.1  # and the noise is not negligible in s


@needs_cc
def test_abrupt_change_is_where_the_paper_puts_it(paper_artifacts):
    """w = 7.5 sin(1.5 pi t) for 5 < t < 10 s, else 0.2 sin(1.5 pi t) (4.3 (b))."""
    art = paper_artifacts
    fw = art.disturbance("abrupt")
    t = np.linspace(0.0, 20.0, 40001)
    w = np.asarray(fw.map(t.size)(t.reshape(1, -1)), float).ravel()
    inside = (t > ABRUPT_WINDOW[0]) & (t < ABRUPT_WINDOW[1])
    np.testing.assert_allclose(w[inside], 7.5 * np.sin(1.5 * np.pi * t[inside]), rtol=0, atol=1e-12)
    np.testing.assert_allclose(w[~inside], 0.2 * np.sin(1.5 * np.pi * t[~inside]), rtol=0, atol=1e-12)
    eps = 1e-9
    w5 = np.asarray(fw(np.array([5.0 - eps, 5.0 + eps])), float).ravel()
    assert w5[0] == pytest.approx(-0.2, abs=1e-6) and w5[1] == pytest.approx(-7.5, abs=1e-6)  # jump at t = 5
    d = 0.1  # at t = 10 sin(15 pi) = 0: the amplitude changes back, seen a little either side
    w10 = np.asarray(fw(np.array([10.0 - d, 10.0 + d])), float).ravel()
    assert abs(w10[0]) == pytest.approx(7.5 * abs(np.sin(1.5 * np.pi * d)), rel=1e-9)
    assert abs(w10[1]) == pytest.approx(0.2 * abs(np.sin(1.5 * np.pi * d)), rel=1e-9)
    wn = np.asarray(art.disturbance("nominal").map(t.size)(t.reshape(1, -1)), float).ravel()
    np.testing.assert_allclose(wn, 0.2 * np.sin(1.5 * np.pi * t), rtol=0, atol=1e-12)


@needs_cc
def test_sat_with_a_wide_layer_removes_the_sampling_chattering(paper_artifacts, runs):
    """sign: u alternates sample by sample; sat with delta > (mu + vhat) dt settles."""
    sign = run_metrics(runs["nominal", "adaptive"])
    assert sign["u_sign_change_fraction"] > 0.9
    sat = run_metrics(
        simulate(paper_artifacts, "nominal", "adaptive", overrides={"switching": "sat", "boundary_layer": 0.2})
    )
    assert sat["u_sign_change_fraction"] < 0.01
    assert sat["control_total_variation"] < 1e-3 * sign["control_total_variation"]
    assert sat["residual_x1"] < sign["residual_x1"]


# -- metrics and figures helpers ---------------------------------------------------------------------


def test_settling_time_and_sign_changes_on_known_signals():
    t = np.arange(0, 10, 0.001)
    x = np.exp(-t)
    ts = settling_time(t, x, 0.02)
    assert ts == pytest.approx(np.log(50), abs=0.0011)
    assert settling_time(t, np.full_like(t, 0.01), 0.02) == 0.0
    assert settling_time(t, np.ones_like(t), 0.02) is None
    assert settling_time(t, np.where(t > 9.5, np.nan, 0.0), 0.02) is None
    u = np.array([1.0, -1.0, -1.0, 2.0, 0.0, 0.0, 3.0])
    assert sign_changes(u) == 4  # 1->-1, -1->2, 2->0, 0->3
    assert sign_changes(np.column_stack([u, u])) == 8


def test_minmax_decimation_keeps_every_extreme():
    rng = np.random.default_rng(0)
    t = np.arange(20000) * 0.001
    y = np.where(np.arange(20000) % 2, 150.0, -150.0) + rng.normal(0, 1, 20000)
    tt, yy = minmax_decimate(t, y, bins=1000)
    assert len(tt) == 2000 and np.all(np.diff(tt) >= 0)
    assert yy.max() == y.max() and yy.min() == y.min()
    per = 20
    np.testing.assert_array_equal(np.sort(yy.reshape(-1, 2), axis=1)[:, 1], y.reshape(-1, per).max(axis=1))
    short = np.arange(10.0)
    assert minmax_decimate(short, short)[0] is short


# -- the command --------------------------------------------------------------------------------------


def _tree_digest(*folders: Path) -> str:
    h = hashlib.sha256()
    for folder in folders:
        for p in sorted(folder.rglob("*")):
            if p.is_file() and "__pycache__" not in p.parts:
                h.update(str(p.relative_to(ROOT)).encode())
                h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def paper_out(request, tmp_path_factory):
    """One `smcgen paper -o OUT` run, away from the checkout, shared by the tests of the command's output.

    Under pytest-xdist every worker that runs one of these tests asks for it: the first runs the command
    under a file lock in the session's shared temporary folder, the others wait and read its result.
    """
    if not HAS_CC:
        pytest.skip("no C compiler on this machine")
    base = tmp_path_factory.getbasetemp()
    shared = base.parent if getattr(request.config, "workerinput", None) is not None else base
    record = shared / "paper_out.json"
    with open(shared / "paper_out.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not record.exists():
            before = _tree_digest(ROOT / "derivation", ROOT / "generated")
            cwd = Path(tempfile.mkdtemp(prefix="paper_cwd", dir=shared))
            out = cwd / "out"
            res = subprocess.run(
                [sys.executable, "-m", "smcgen", "paper", "-o", str(out)],
                capture_output=True,
                text=True,
                cwd=cwd,
                check=False,
            )
            after = _tree_digest(ROOT / "derivation", ROOT / "generated")
            data = {"out": str(out), "returncode": res.returncode, "stderr": res.stderr, "unchanged": before == after}
            record.write_text(json.dumps(data))
        data = json.loads(record.read_text())
    res = subprocess.CompletedProcess([], data["returncode"], "", data["stderr"])
    return Path(data["out"]), res, data["unchanged"]


def test_paper_command_end_to_end(paper_out):
    """`smcgen paper -o OUT` writes figures 2-10, tables, claims, verification and an index; the repo is unchanged."""
    out, res, unchanged = paper_out
    assert res.returncode == 0, res.stderr
    assert "smcgen paper" in res.stderr and "smcgen: paper: wrote" in res.stderr  # progress and the final line
    # run away from the checkout: the packaged spec, generated into the cache (no generated/ here)
    assert "generated into the cache" in (out / "README.md").read_text()
    for stem in FIGURES:
        assert (out / f"{stem}.png").stat().st_size > 10_000
        assert (out / f"{stem}.pdf").stat().st_size > 5_000
    assert sorted(p.name[:5] for p in out.glob("fig*.png")) == [f"fig{i:02d}" for i in range(2, 11)]
    index = (out / "README.md").read_text()
    for name in (
        "metrics.md",
        "metrics.csv",
        "ablation.md",
        "ablation.csv",
        "verification.md",
        "results.md",
        "claims.json",
        "runs.json",
        *(f"{s}.png" for s in FIGURES),
    ):
        assert (out / name).is_file(), name
        assert f"]({name})" in index, name
    assert "audit" in index
    with open(out / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 16  # 4 laws x 4 scenarios
    assert {r["status"] for r in rows} == {"ok"}
    assert {(r["run_scenario"], r["run_law"]) for r in rows} == {
        (s, law) for s in TRUE_BOUND for law in ("adaptive", "barrier", "fixed", "reference")
    }
    abl = (out / "ablation.csv").read_text()
    assert "switch_fraction" in abl and "boundary_layer" in abl and "gamma" in abl
    runs = json.loads((out / "runs.json").read_text())
    assert runs["meta"]["wall_s"] > 0 and runs["meta"]["runs"] == len(runs["runs"])  # timing is reported, not tested
    assert runs["meta"]["swept"] > 0  # the variations went through the sweep machinery
    by_key = {r["key"]: r for r in runs["runs"]}
    assert by_key["nominal/adaptive[switch_fraction=0.0]"]["metrics"]["switch_time"] is None
    assert by_key["abrupt/fixed[v=7.5]"]["overrides"] == {"v": 7.5}
    assert by_key["noise/adaptive[scenario.noise.power=1e-06]"]["overrides"] == {"scenario.noise.power": 1e-06}
    results = (out / "results.md").read_text()
    assert "**holds**" in results and "**fails**" in results and "(i)" in results and "(iv)" in results
    assert not list(out.parent.glob(".out.tmp-*"))  # the staging folder is gone
    assert unchanged


# -- claims.json (CONTRACT.md 5.6) ------------------------------------------------------------------------

CLAIM_KEYS = {"id", "figure", "statement", "baseline_verdict", "verdict", "conditions"}
CONDITION_KEYS = {"choice", "value", "verdict", "evidence"}
REQUIRED_CHOICES = {"dt", "reference.G", "reference.beta", "noise", "guard", "switch_fraction", "plant.c"}


@pytest.fixture(scope="module")
def claims(paper_out):
    out, res, _ = paper_out
    assert res.returncode == 0, res.stderr
    return json.loads((out / "claims.json").read_text())


def test_claims_json_follows_the_schema(claims):
    assert set(claims) == {"claims"} and claims["claims"]
    ids = [c["id"] for c in claims["claims"]]
    assert len(ids) == len(set(ids))
    for c in claims["claims"]:
        assert set(c) == CLAIM_KEYS, c["id"]
        assert isinstance(c["id"], str) and c["id"]
        assert c["figure"] is None or isinstance(c["figure"], str)
        assert isinstance(c["statement"], str) and c["statement"]
        assert c["baseline_verdict"] in ("holds", "fails")
        assert c["verdict"] in ("holds", "fails", "depends")
        assert isinstance(c["conditions"], list) and c["conditions"], c["id"]
        for cond in c["conditions"]:
            assert set(cond) == CONDITION_KEYS, (c["id"], cond)
            assert isinstance(cond["choice"], str) and cond["choice"]
            assert cond["verdict"] in ("holds", "fails")
            assert isinstance(cond["evidence"], str) and cond["evidence"]
            json.dumps(cond["value"])  # any JSON value


def test_every_verdict_is_consistent_with_its_conditions(claims):
    """ "depends" exactly where the one-at-a-time variations disagree; else the baseline verdict."""
    for c in claims["claims"]:
        seen = {cond["verdict"] for cond in c["conditions"]} | {c["baseline_verdict"]}
        expected = "depends" if len(seen) > 1 else c["baseline_verdict"]
        assert c["verdict"] == expected, c["id"]
        # the spec's own value of a choice gives the baseline verdict, with the baseline's evidence
        spec_rows = [cond for cond in c["conditions"] if cond["evidence"].startswith("the spec's choice")]
        assert spec_rows, c["id"]
        assert all(cond["verdict"] == c["baseline_verdict"] for cond in spec_rows), c["id"]
        per_choice = {}
        for cond in c["conditions"]:
            per_choice.setdefault(cond["choice"], []).append(cond)
        for choice, rows in per_choice.items():
            assert sum(r["evidence"].startswith("the spec's choice") for r in rows) == 1, (c["id"], choice)
            assert len({json.dumps(r["value"]) for r in rows}) == len(rows), (c["id"], choice)  # no value twice


def test_the_open_choices_are_varied(claims, paper_out):
    choices = {cond["choice"] for c in claims["claims"] for cond in c["conditions"]}
    assert REQUIRED_CHOICES <= choices, REQUIRED_CHOICES - choices
    subs = sorted(
        {cond["value"] for c in claims["claims"] for cond in c["conditions"] if cond["choice"] == "plant_substeps"}
    )
    assert subs == [1, 10, 100]  # the 1 ms controller against a plant integrated at dt / K (CONTRACT 5.5)
    dts = sorted({cond["value"] for c in claims["claims"] for cond in c["conditions"] if cond["choice"] == "dt"})
    assert dts == pytest.approx([1e-5, 1e-4, 1e-3])
    noise = {cond["value"] for c in claims["claims"] for cond in c["conditions"] if cond["choice"] == "noise"}
    assert sorted(noise) == pytest.approx([0.01, 0.1])
    # the claims the issue names flip where it says they do
    by = {c["id"]: c for c in claims["claims"]}
    flips = {
        (cond["choice"], json.dumps(cond["value"]))
        for cond in by["fig2_faster"]["conditions"]
        if cond["verdict"] != by["fig2_faster"]["baseline_verdict"]
    }
    assert ("reference.G", "[[2, 1]]") in flips
    acc = by["fig2_more_accurate"]
    assert {cond["choice"] for cond in acc["conditions"] if cond["verdict"] != acc["baseline_verdict"]} >= {
        "dt",
        "reference.beta",
    }
    assert by["thm2_reaching_bound"]["baseline_verdict"] == "holds"
    assert by["thm34_barrier_holds_noise"]["baseline_verdict"] == "fails"
    results = (paper_out[0] / "results.md").read_text()
    assert "plant_substeps" in results and "integrates the plant with K RK4 steps per sample" in results


def test_results_md_tabulates_every_claim_and_the_paper_side_by_side(claims, paper_out):
    results = (paper_out[0] / "results.md").read_text()
    for c in claims["claims"]:
        row = next(line for line in results.splitlines() if line.startswith(f"| `{c['id']}` |"))
        assert f"**{c['verdict']}**" in row, c["id"]
    for heading in (
        "## The paper against ours, side by side",
        "## A fair comparison",
        "## Notes on the figures",
        "Theorem 2: reaching time of σ = 0",
        "matched peak",
    ):
        assert heading in results, heading


def test_committed_results_md_has_the_verdicts_of_the_code(claims):
    """docs/results.md is a copy of OUT/results.md: its claims table has the verdicts this code computes."""
    committed = (ROOT / "docs" / "results.md").read_text()
    for c in claims["claims"]:
        rows = [line for line in committed.splitlines() if line.startswith(f"| `{c['id']}` |")]
        assert rows, f"docs/results.md has no row for {c['id']}: copy OUT/results.md of `smcgen paper`"
        cells = re.split(r"(?<!\\)\|", rows[0])  # the cells; an escaped \| is part of a cell
        assert f"**{c['verdict']}**" in cells[5], f"{c['id']}: docs/results.md is stale; copy OUT/results.md"


# -- the claims machinery without simulations ----------------------------------------------------------------


def test_verdict_depends_exactly_when_a_condition_disagrees():
    from smcgen.apps.paper.claims import CLAIMS, Condition, Verdict

    spec = Condition("dt", 1e-3, "dt = 1 ms", (("scenario.dt", 1e-3),), spec=True)
    fine = Condition("dt", 1e-4, "dt = 0.1 ms", (("scenario.dt", 1e-4),))
    claim = CLAIMS[0]
    same = Verdict(claim, True, "ev", ((spec, True, "ev"), (fine, True, "ev2")))
    assert same.verdict == "holds" and same.flips() == [] and same.depends_on() == []
    flip = Verdict(claim, True, "ev", ((spec, True, "ev"), (fine, False, "ev2")))
    assert flip.verdict == "depends" and flip.depends_on() == ["dt"]
    js = flip.as_json()
    assert js["baseline_verdict"] == "holds" and js["verdict"] == "depends"
    assert js["conditions"][0]["evidence"].startswith("the spec's choice")
    assert js["conditions"][1]["evidence"].startswith("dt = 0.1 ms (--set scenario.dt=0.0001)")


def test_a_condition_touches_only_the_runs_it_concerns():
    from smcgen.apps.paper.claims import Condition
    from smcgen.apps.paper.study import make_run

    ref_only = Condition("reference.G", [[2, 1]], "G", (("reference.G", ((2, 1),)),), laws=("reference",))
    noisy = Condition("noise", 0.01, "std", (("scenario.noise.power", 1e-6),), noisy=True)
    prop, ref = make_run("noise", "adaptive", mu=5.0), make_run("nominal", "reference")
    assert ref_only.apply(prop) == prop
    assert ref_only.apply(ref).as_dict() == {"reference.G": [[2, 1]]}
    assert noisy.apply(ref) == ref
    assert noisy.apply(prop).as_dict() == {"mu": 5.0, "scenario.noise.power": 1e-6}
    assert noisy.apply(prop).key == "noise/adaptive[mu=5.0,scenario.noise.power=1e-06]"


def test_match_effort_bisects_a_monotone_measure_and_reports_an_unreachable_target():
    from smcgen.apps.paper.study import match_effort

    calls = []

    def measure(ov):
        calls.append(ov)
        return 3.0 * ov["g"] ** 2

    m = match_effort(measure, lambda lam: {"g": 2.0 * lam}, 300.0, law="x", measure="e", bracket=(0.1, 100.0))
    assert m.ok and m.scale == pytest.approx(5.0, rel=1e-3)
    assert m.overrides == {"g": pytest.approx(10.0, rel=1e-3)} and m.achieved == pytest.approx(300.0, rel=2e-3)
    assert len(calls) == m.evaluations < 30
    far = match_effort(measure, lambda lam: {"g": lam}, 1e9, law="x", measure="e", bracket=(1.0, 10.0))
    assert not far.ok and far.reach == (3.0, 300.0) and far.overrides == {}


@needs_cc
def test_stale_committed_artifacts_are_generated_into_the_cache_not_the_checkout(tmp_path, monkeypatch):
    checkout = tmp_path / "checkout"
    spec = checkout / "derivation" / "plasma_torch.toml"
    spec.parent.mkdir(parents=True)
    spec.write_text(PAPER_SPEC.read_text())
    monkeypatch.chdir(checkout)  # generated/plasma_torch is looked for under the current folder
    art, source = _artifacts(spec)
    assert "not current" in source and "no artifacts" in source
    assert art.folder.parent == cache_dir() / "artifacts"
    assert sorted(p.name for p in checkout.iterdir()) == ["derivation"]  # nothing beside the spec
    assert simulate(art, "nominal", "adaptive").ok


def test_current_committed_artifacts_are_used_read_only(monkeypatch):
    monkeypatch.chdir(ROOT)
    with packaged_spec() as spec:
        art, source = _artifacts(spec)
    assert source == "committed artifacts `generated/plasma_torch` (current, used read-only)"
    assert art.folder.resolve() == (ROOT / "generated" / "plasma_torch").resolve()


def test_packaged_paper_spec_is_the_derivation_spec():
    """`smcgen paper` runs the spec shipped as package data: byte for byte derivation/plasma_torch.toml."""
    resource = resources.files("smcgen.apps.paper") / "plasma_torch.toml"
    assert resource.read_bytes() == PAPER_SPEC.read_bytes(), (
        "src/smcgen/apps/paper/plasma_torch.toml differs from derivation/plasma_torch.toml: copy it"
    )
    with packaged_spec() as spec:
        assert spec.read_bytes() == PAPER_SPEC.read_bytes()


@needs_cc
def test_paper_refuses_an_out_that_is_a_file(tmp_path):
    target = tmp_path / "file"
    target.write_text("keep")
    res = subprocess.run(
        [sys.executable, "-m", "smcgen", "paper", "-o", str(target)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        check=False,
    )
    assert res.returncode == 2 and "expected a folder" in res.stderr and "Traceback" not in res.stderr
    assert target.read_text() == "keep" and sorted(p.name for p in tmp_path.iterdir()) == ["file"]


def test_paper_writes_the_robustness_study(paper_out):
    """CONTRACT.md 5.8/5.9 worked example: robustness.png and .json, linked from the index, with a boundary."""
    out = paper_out[0]
    assert (out / "robustness.png").stat().st_size > 10_000
    assert "](robustness.png)" in (out / "README.md").read_text()
    data = json.loads((out / "robustness.json").read_text())
    assert [p["x"] for p in data["panels"]] == ["c", "actuator_tau"]
    verdicts = {c["verdict"] for p in data["panels"] for c in p["cells"]}
    assert {"settled", "not settled"} <= verdicts  # the grid crosses the boundary
    model = next(c for c in data["panels"][1]["cells"] if c["delay"] == 0 and c["actuator_tau"] == 0)
    assert model["verdict"] == "settled"


def test_disturbance_grid_memo_is_keyed_by_the_manifest_not_the_folder():
    """``disturbance_on_grid`` evaluates a grid once per artifacts content, scenario and times: the same folder
    generated again with another w (another manifest digest) gets its own w, and other times their own."""
    from types import SimpleNamespace

    import casadi as ca

    from smcgen.apps.paper.study import disturbance_on_grid

    t = ca.SX.sym("t")
    calls = []

    def fake(digest: str, amplitude: float) -> SimpleNamespace:
        fw = ca.Function("w", [t], [amplitude * ca.sin(t)])

        def disturbance(scenario: str) -> ca.Function:
            calls.append((digest, scenario))
            return fw

        return SimpleNamespace(
            folder="generated/same", manifest=SimpleNamespace(digest=digest), disturbance=disturbance
        )

    tt = np.linspace(0.0, 1.0, 11)
    first = disturbance_on_grid(fake("digest-a", 1.0), "nominal")(tt)
    again = disturbance_on_grid(fake("digest-a", 1.0), "nominal")(tt)
    other = disturbance_on_grid(fake("digest-b", 2.0), "nominal")(tt)
    np.testing.assert_array_equal(first.ravel(), np.sin(tt))
    assert again is first  # the memo's array, read-only
    assert not first.flags.writeable
    np.testing.assert_array_equal(other.ravel(), 2.0 * np.sin(tt))
    finer = disturbance_on_grid(fake("digest-a", 1.0), "nominal")(np.linspace(0.0, 1.0, 21))
    np.testing.assert_array_equal(finer.ravel(), np.sin(np.linspace(0.0, 1.0, 21)))
