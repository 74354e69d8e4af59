"""``smcgen tune`` (issue 16, CONTRACT.md 5.6): gains chosen by optimisation through the generated closed loop.

* the AD gradient of the horizon (P(F) solved from (3) in CasADi) matches central finite differences of
  the simulator (through the gate: P re-solved by SciPy) at the baseline, with smooth switching and no
  mode switch inside the stencil;
* on a double integrator with a known best F (ISE of the ideal sliding motion (1 + F^2) / (2 F), least
  at F = 1) both methods find it;
* ``smcgen simulate`` on tuned.toml reproduces the nominal metrics of tune.json, and tuned.toml passes
  ``smcgen verify``;
* bad input (an unknown variable, bad bounds, a bad objective) is one message, exit 2, nothing written.

Horizons are short (``scenario.t_final`` overridden) so the module runs in seconds.
"""

from __future__ import annotations

import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from conftest import PAPER_SPEC, ROOT, needs_cc
from smcgen.apps.tune import (
    DEFAULT_OBJECTIVE,
    P_EXACT_TOLERANCE,
    AdObjective,
    Problem,
    p_exact_error,
    parse_objective,
    parse_vary,
    tune,
    tuned_spec_text,
)
from smcgen.cli import main
from smcgen.core.errors import SpecError
from smcgen.engines.simulator import simulate

pytestmark = needs_cc

DI_SPEC = ROOT / "tests" / "specs" / "double_integrator.toml"
SHORT = {"scenario.t_final": 1.0}
GRAD_VARS = "mu,Gamma,epsilon,F"


@pytest.fixture(scope="module")
def smooth_problem(paper_artifacts):
    """The paper plant tuned by the gradient method: sgn becomes tanh with delta = epsilon / 2 = 0.15."""
    pb = Problem.build(
        paper_artifacts,
        GRAD_VARS,
        samples=2,
        x0_spread=0.05,
        amplitude=(0.8, 1.2),
        method="gradient",
        overrides=SHORT,
        workers=1,
    )
    yield pb
    pb.close()


@pytest.fixture(scope="module")
def smooth_ad(smooth_problem):
    return AdObjective(smooth_problem, threads=1)


@pytest.fixture(scope="module")
def di_artifacts():
    from smcgen.build.pipeline import resolve_artifacts

    return resolve_artifacts(DI_SPEC, None, write=False)


# --------------------------------------------------------------------------- objective and variables


def test_default_objective_scores_two_at_the_baseline(smooth_problem):
    assert parse_objective(None).text == DEFAULT_OBJECTIVE
    assert smooth_problem.objective_of(smooth_problem.baseline_M) == pytest.approx(2.0, abs=1e-12)
    assert smooth_problem.fixed["switching"] == "tanh" and smooth_problem.fixed["boundary_layer"] == pytest.approx(0.15)


def test_objective_language_is_the_specs():
    ob = parse_objective("max(iae / iae_0, 0.5) + 0.1 * tv / tv_0 + ifelse(reach_time > 1, 1, 0)")
    assert ob.used == ("iae", "control_total_variation", "reach_time") and not ob.smooth
    m = np.zeros(11)  # METRICS: iae_scaled (issue 22) is the 11th
    m[0], m[3], m[6] = 2.0, 5.0, 2.0
    m0 = np.ones(11)
    assert ob(m, m0) == pytest.approx(2.0 + 0.5 + 1.0)
    for text, needle in [
        ("iae +", "syntax error"),
        ("iea / iae_0", "unknown name 'iea'"),
        ("__import__('os')", 'names starting with "_"'),
        ("3", "uses no metric"),
    ]:
        with pytest.raises(SpecError, match="--objective") as exc:
            parse_objective(text)
        assert needle in str(exc.value)


def test_vary_syntax():
    assert parse_vary("mu=10:300,Gamma") == {"mu": (10.0, 300.0), "Gamma": None}
    assert parse_vary(["controller.F=0.5:50", "epsilon"]) == {"F": (0.5, 50.0), "epsilon": None}
    for bad, needle in [("mu=300:10", "LO < HI"), ("mu=a:b", "numbers"), ("mu,mu", "twice"), ("mu=1", "LO:HI")]:
        with pytest.raises(SpecError, match=needle):
            parse_vary(bad)


def test_hurwitz_parametrisation_of_the_paper_F(smooth_problem):
    """theta = log of the coefficients of s^2 + f2 s + f1: every theta is a Hurwitz F; the box is exact."""
    (F,) = [v for v in smooth_problem.variables if v.name == "F"]
    assert F.kind == "hurwitz" and F.exact_box
    rng = np.random.default_rng(3)
    A11, A12 = smooth_problem.A11, smooth_problem.A12
    for th in rng.uniform(F.lower, F.upper, (50, 2)):
        f = np.array(F.value(th))
        assert np.all(np.linalg.eigvals(A11 - A12 @ f).real < 0)
    np.testing.assert_allclose(F.value(F.start), [[5.0, 5.0]], rtol=1e-14)


# --------------------------------------------------------------------------- the gradient


def test_ad_objective_and_P_are_the_gates(smooth_problem, smooth_ad):
    """The differentiated horizon gives the simulator's objective, and P(F) from (3) in CasADi is the gate's."""
    pb = smooth_problem
    assert smooth_ad.value(pb.start) == pytest.approx(2.0, rel=1e-9)
    th = pb.start + np.array([0.3, -0.2, 0.1, 0.4, -0.5])
    assert smooth_ad.value(th) == pytest.approx(pb.evaluate([th])[0], rel=1e-9)
    for t in (pb.start, th):
        P_gate = pb.art.resolve(pb.law, pb.scenarios[0], {**pb.fixed, **pb.values(t)}).P
        np.testing.assert_allclose(smooth_ad.P(t), P_gate, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(smooth_ad.P(pb.start), [[1.1, 0.1], [0.1, 0.12]], rtol=1e-14)
    assert not np.allclose(smooth_ad.P(th), smooth_ad.P(pb.start))


def test_ad_gradient_matches_central_differences(smooth_problem, smooth_ad):
    """At the baseline: |g_AD - g_FD| <= 1e-6 + 1e-4 |g_FD| per coordinate, FD of the simulator (the gate's P)."""
    pb = smooth_problem
    th0 = pb.start
    J, g = smooth_ad.value_and_gradient(th0)
    assert J == pytest.approx(2.0, rel=1e-9)
    h = 1e-5
    stencil = []
    for i in range(len(th0)):
        e = np.zeros_like(th0)
        e[i] = h
        stencil += [th0 + e, th0 - e]
    # no mode switch inside the stencil: the same mode and guard sequences at every point, on every draw
    for d in pb.draws:
        ref = None
        for th in [th0, *stencil]:
            res = simulate(
                pb.art,
                d["scenario"],
                pb.law,
                overrides={**pb.fixed, **pb.values(th)},
                x0=d.get("x0"),
                disturbance_amplitude=d.get("disturbance_amplitude", 1.0),
                engine="fused",
            )
            key = (res.mode.tobytes(), res.guard.tobytes())
            assert ref is None or key == ref, "a mode switch moved inside the stencil"
            ref = key
    f = pb.evaluate(stencil)
    fd = (np.array(f[0::2]) - np.array(f[1::2])) / (2 * h)
    assert np.all(np.abs(g - fd) <= 1e-6 + 1e-4 * np.abs(fd)), (g, fd)
    assert np.abs(g).max() > 1e-2  # the check is not vacuous


# --------------------------------------------------------------------------- a known optimum


@pytest.mark.parametrize("method", ["gradient", "derivative-free"])
def test_both_methods_find_the_best_F_of_a_double_integrator(di_artifacts, method):
    """ISE of x' = -F x, v = -F x from x(0) = 1 is (1 + F^2) / (2 F): least at F = 1 (the simulated loop: 0.9995)."""
    with Problem.build(di_artifacts, "F=0.2:5", objective="ise / ise_0", method=method, workers=1) as pb:
        assert [v.kind for v in pb.variables] == ["hurwitz"]
        res = tune(pb, method=method, max_evaluations=40, verify=False)
    (F,) = res.tuned["F"][0]
    assert F == pytest.approx(1.0, abs=0.01), res.solver
    # the objective is the simulated ISE ratio ise(F = 1) / ise(F = 3) (about 1 / ((1 + 9) / 6) of the ideal motion)
    ise = {f: simulate(di_artifacts, overrides={"F": [[f]]}, engine="fused").summary()["ise"] for f in (1.0, 3.0)}
    assert res.tuned_objective == pytest.approx(ise[1.0] / ise[3.0], rel=1e-4)
    assert ise[1.0] / ise[3.0] == pytest.approx(0.6, rel=0.05)
    assert res.tuned_objective < res.baseline_objective == 1.0


# --------------------------------------------------------------------------- candidates and checks


def test_a_candidate_that_fails_a_design_check_is_never_simulated(smooth_problem):
    """An ill-conditioned F passes the gate (residual 1e-9) but not p_solves_3 of verify (1e-12): refused."""
    pb = smooth_problem
    (F,) = [v for v in pb.variables if v.name == "F"]
    i = sum(v.size for v in pb.variables[: pb.variables.index(F)])
    th = pb.start.copy()
    th[i : i + 2] = [math.log(120.0), math.log(0.02)]  # s^2 + 120 s + 0.02: poles -1.7e-4 and -120
    vals = pb.values(th)
    rv = pb.art.resolve(pb.law, pb.scenarios[0], {**pb.fixed, **vals})  # the gate runs it
    assert p_exact_error(pb.A11, pb.A12, np.array(vals["F"]), pb.Q, rv.P) > P_EXACT_TOLERANCE
    before = pb.simulations
    assert pb.evaluate([th]) == [math.inf]
    assert pb.simulations == before
    assert p_exact_error(pb.A11, pb.A12, np.array([[5.0, 5.0]]), pb.Q, pb.art.resolve().P) < 1e-15


def test_the_quasi_sliding_band_of_verify_is_a_constraint(smooth_problem):
    """epsilon >= dt (1 + sqrt(mu + |w|))^2 iff verify's barrier fixed point exists (every scenario of the spec)."""
    from smcgen.verify.discrete import barrier_fixed_point

    pb = smooth_problem
    assert [W for _, W in pb.band] == pytest.approx([0.2, 0.2, 7.5, 7.5], rel=1e-9)  # nominal, noise, abrupt, both
    rng = np.random.default_rng(1)
    for mu, eps in zip(10 ** rng.uniform(-1, 3, 300), 10 ** rng.uniform(-3, 0, 300), strict=True):
        exists = all(barrier_fixed_point(dt, eps, mu, W) is not None for dt, W in pb.band)
        if not any(abs(eps / (dt * (1 + math.sqrt(mu + W)) ** 2) - 1) < 1e-3 for dt, W in pb.band):
            assert pb.band_ok({"mu": mu, "epsilon": eps}, margin=0.0) == exists
    th = pb.start.copy()
    th[2] = math.log(0.01)  # epsilon = 0.01 with mu = 150: the barrier phase cannot hold at dt = 1e-3
    before = pb.simulations
    assert not pb.feasible(th) and pb.evaluate([th]) == [math.inf] and pb.simulations == before


def test_tuned_spec_text_keeps_the_spec_and_its_comments():
    text = PAPER_SPEC.read_text()
    ov = {"mu": 12.5, "F": [[1.25, 3.5]], "switching": "tanh", "boundary_layer": 0.15, "scenario.t_final": 2.0}
    new = tuned_spec_text(text, ov, ["nominal"])
    raw = tomllib.loads(new)
    assert raw["controller"]["mu"] == 12.5 and raw["controller"]["F"] == [[1.25, 3.5]]
    assert raw["controller"]["switching"] == "tanh" and raw["controller"]["boundary_layer"] == 0.15
    assert raw["scenario"]["nominal"]["t_final"] == 2.0 and raw["scenario"]["noise"]["t_final"] == 20.0
    # the comment of a changed value described the old one: it says what the value was, in its column (issue 22)
    assert "mu = 12.5                           # smcgen tune: was 150" in new
    assert "F = [[1.25, 3.5]]                   # smcgen tune: was [[5, 5]]" in new and "(13)" not in new
    assert "t_final = 2.0  # smcgen tune: was 20.0" in new
    assert new.count("#") == text.count("#") + 2  # t_final had no comment; the header line
    assert new.startswith("# smcgen tune: the spec plasma_torch with tuned values; unmarked comments are its own")
    # a spec of its own name: its artifacts never replace the tuned spec's (generated/<name>_tuned)
    assert raw["name"] == "plasma_torch_tuned"
    assert tomllib.loads(tuned_spec_text(new, {"mu": 13.0}, ["nominal"]))["name"] == "plasma_torch_tuned"
    old, changed = text.splitlines(), new.splitlines()
    assert len(changed) == len(old) + 3  # the header line, switching and boundary_layer added, nothing else moved


def test_tuned_spec_text_keeps_no_stale_comment():
    """issue 22: a comment written for a value the tuning changed is replaced, or marked as the spec's."""
    text = PAPER_SPEC.read_text()
    layout = (
        "# the surface (6): A11 - A12 F has the poles -5 +- j sqrt(5)\n"
        "F = [\n    [5, 5],  # row 1: the paper's 4.2\n]  # section 4.2\n"
    )
    text = text.replace("F = [[5, 5]]                        # section 4.2\n", layout)
    text = text.replace("mu = 150 ", "# the switching gain, 150 in the paper\n  mu = 150 ")
    assert layout in text and "\n  mu = 150" in text and tomllib.loads(text)["controller"]["F"] == [[5, 5]]
    new = tuned_spec_text(text, {"mu": 12.5, "F": [[1.25, 3.5]]}, ["nominal"])
    assert tomllib.loads(new)["controller"]["F"] == [[1.25, 3.5]] and tomllib.loads(new)["controller"]["mu"] == 12.5
    lines = new.splitlines()
    # a value over several lines: its inner comments go with it, the one after it says what the value was
    i = lines.index("F = [[1.25, 3.5]]  # smcgen tune: was [[5, 5]]")
    assert "row 1" not in new and "section 4.2\n" not in new.split("[scenario")[0]
    # the comment lines right above a changed key are kept, marked as written for the old value
    assert lines[i - 2 : i] == [
        "# the surface (6): A11 - A12 F has the poles -5 +- j sqrt(5)",
        "# smcgen tune: F tuned from [[5, 5]]; the comment above was written for that value",
    ]
    j = lines.index("  mu = 12.5                           # smcgen tune: was 150")  # the comment column kept
    assert lines[j - 2 : j] == [
        "# the switching gain, 150 in the paper",
        "  # smcgen tune: mu tuned from 150; the comment above was written for that value",
    ]
    # the comments of the values left alone stay as they were; the header says whose they are
    assert "gamma = [0.1]                       # (6)" in lines and lines[0].startswith("# smcgen tune: the spec")
    # tuned again: the notes and the header are replaced, not repeated
    again = tuned_spec_text(new, {"mu": 13.0}, ["nominal"])
    assert again.count("# smcgen tune: mu tuned from") == 1 and "mu tuned from 12.5;" in again
    assert "mu = 13.0" in again and "was 12.5" in again and again.count("# smcgen tune: the spec") == 1
    assert len(again.splitlines()) == len(lines)


# --------------------------------------------------------------------------- the command line


def _run(argv, capsys):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_cli_tune_then_simulate_reproduces_tune_json(tmp_path, paper_artifacts, capsys):
    """tune the paper spec; `smcgen simulate tuned.toml` gives tune.json's nominal metrics; verify passes."""
    out = tmp_path / "tuned"
    code, stdout, stderr = _run(
        [
            "tune",
            PAPER_SPEC,
            "--artifacts",
            paper_artifacts.folder,
            "--vary",
            "mu=5:300,Gamma,epsilon",
            "--vary",
            "F",
            "--samples",
            "2",
            "--x0-spread",
            "0.05",
            "--amplitude",
            "0.5:1.5",
            "--max-evaluations",
            "17",
            "--workers",
            "1",
            "--no-progress",
            "-o",
            out,
        ],
        capsys,
    )
    assert code == 0, stderr
    assert "held-out (2 draws)" in stdout
    tj = json.loads((out / "tune.json").read_text())
    for key in ("variables", "method", "objective", "draws", "baseline", "tuned", "heldout", "evaluations", "wall_s"):
        assert key in tj
    assert [v["name"] for v in tj["variables"]] == ["mu", "Gamma", "epsilon", "F"]
    assert tj["variables"][0]["bounds"] == [5.0, 300.0] and tj["variables"][0]["baseline"] == 150
    assert tj["method"] == "derivative-free" and tj["objective"] == DEFAULT_OBJECTIVE
    assert tj["baseline"]["objective"] == pytest.approx(2.0) and tj["evaluations"] == 17
    assert tj["tuned"]["objective"] <= tj["baseline"]["objective"]
    assert set(tj["heldout"]) >= {"baseline", "tuned", "draws"} and tj["heldout"]["draws"]["samples"] == 2
    assert tj["heldout"]["baseline"] == pytest.approx(2.0) and tj["verify"]["passed"]
    assert (out / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    tuned = tomllib.loads((out / "tuned.toml").read_text())
    assert tuned["controller"]["mu"] == tj["variables"][0]["tuned"]
    assert tuned["controller"]["F"] == tj["variables"][3]["tuned"]
    # simulate reproduces the nominal metrics (both engines give the same bits)
    sim = tmp_path / "sim"
    code, _, stderr = _run(
        ["simulate", out / "tuned.toml", "--artifacts", tmp_path / "art", "--engine", "fused", "-o", sim], capsys
    )
    assert code == 0, stderr
    summary = json.loads((sim / "summary.json").read_text())
    nominal = tj["tuned"]["metrics"]["nominal"]
    for key in ("iae", "ise", "control_energy", "control_total_variation", "peak_abs_u", "reach_time", "final_state"):
        assert summary[key] == nominal[key], key
    code, _, _ = _run(["verify", out / "tuned.toml"], capsys)
    assert code == 0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--vary", "zeta"), "--vary zeta: not a key of this spec"),
        (("--vary", "Q"), "--vary Q: the weight of (3), not a gain"),
        # the names that can be tuned, in one order whatever the hash seed (Gamma before gamma)
        (("--vary", "P"), "tunable here: ['epsilon', 'F', 'Gamma', 'gamma', 'mu', 'omega', 'switch_fraction',"),
        (("--vary", "reference.eta"), "law 'adaptive' does not use it"),
        (("--vary", "mu=0:10"), "expected 0 < LO < HI"),
        (("--vary", "mu=300:10"), "LO < HI"),
        (("--vary", "switch_fraction=0.5:2"), "0 < LO < HI < 1"),
        (("--vary", "F=-10:-1"), "no F in this box makes A11 - A12 F Hurwitz"),
        (("--vary", "mu", "--objective", "iae / iae_0 +"), "--objective"),
        (("--vary", "mu", "--objective", "iae / iea_0"), "unknown name 'iea_0'"),
        (("--vary", "mu", "--objective", "guard_events / guard_events_0"), "not a finite number at the baseline"),
        (("--vary", "mu", "--objective", "reach_time", "--method", "gradient"), "piecewise constant"),
        (("--vary", "mu", "--samples", "0"), "--samples: expected a positive integer"),
        (("--vary", "mu", "--samples", "2", "--noise-seeds"), "no noise table"),
    ],
)
def test_cli_bad_input_is_one_message_exit_2_nothing_written(tmp_path, paper_artifacts, capsys, args, needle):
    out = tmp_path / "out"
    code, stdout, stderr = _run(
        ["tune", PAPER_SPEC, "--artifacts", paper_artifacts.folder, "--workers", "1", *args, "-o", out], capsys
    )
    assert code == 2, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("smcgen: error:") and needle in lines[0], stderr
    assert not out.exists() and stdout == ""


def test_the_test_spec_is_a_spec():
    assert tomllib.loads(Path(DI_SPEC).read_text())["name"] == "double_integrator"
