"""CONTRACT.md 5.8 (the plant that is not the model) and 5.9 (verdicts) against tests/independent.py.

The toolchain's run with ``true_plant.<name>``, ``scenario.delay`` and ``scenario.actuator_tau``
overrides is compared sample by sample with the independent NumPy implementation
(:func:`independent.simulate_true_plant`, the controller designed on the spec's parameters, the
plant written by hand with the true ones): the first 200 samples to 1e-7 relative, the end of the
run to 1e-6 (up to the first sample at which a decision of the controller is within 1e-9 of
flipping, as tests/test_against_independent.py does).  Both engines give the same bits.
"""

from __future__ import annotations

import functools
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from conftest import ROOT, needs_cc, run_split, smcgen_cli
from independent import simulate_true_plant, verdict
from plants import CASES

pytestmark = needs_cc

SPECS = ROOT / "tests" / "specs"
STRICT = 200
MARGIN_MIN = 1e-9


def _arr(*v: float) -> np.ndarray:
    return np.array(v, dtype=float)


def _paper_rhs(a: float = 5.0, b: float = 3.0, c: float = 0.1):
    def rhs(x, u, w):
        X, Y, Z = x
        return _arr(Y, Z, a * X - b * Y - Z - c * X * Y - X**3 + u[0] + w[0])

    return rhs


def _pendulum_rhs(k: float = 4.0, d: float = 0.5):
    def rhs(x, u, w):
        th, om = x
        return _arr(om, -k * math.sin(th) - d * om + u[0] + w[0])

    return rhs


def _dcmotor_rhs(km=2.0, br=0.25, R=1.5, L=0.4, ke=0.5, kc=0.2):
    def rhs(x, u, w):
        pos, vel, cur = x
        return _arr(vel, -br * vel + km * cur, (-R * cur - ke * vel + u[0]) / L - kc * cur * vel + 0.3 * math.sin(pos)
                    + w[0])  # fmt: skip

    return rhs


def _coupled4_rhs(k1=0.6, k2=0.5):
    def rhs(x, u, w):
        q1, q2, p1, p2 = x
        return _arr(
            0.2 * q1 + 0.5 * q2 + p1,
            -0.5 * q1 + p1 + p2,
            -q1 + 0.5 * q2 - 0.4 * p1 + k1 * q1 * p2 + 2 * u[0] + 0.5 * u[1] + w[0],
            0.8 * q1 - q2 + 0.2 * p1 - 0.3 * p2 + k2 * math.sin(q2) - 0.4 * u[0] + 1.5 * u[1] + w[1],
        )

    return rhs


#: (case, spec, t_final, law, overrides, true rhs, delay, tau)
RUNS = {
    "paper_c": ("plasma_torch", ROOT / "derivation" / "plasma_torch.toml", 2.0, "adaptive",
                {"true_plant.c": 0.3, "true_plant.a": 6.0}, _paper_rhs(a=6.0, c=0.3), 0, None),
    "paper_all": ("plasma_torch", ROOT / "derivation" / "plasma_torch.toml", 2.0, "fixed",
                  {"true_plant.c": 0.15, "scenario.delay": 2, "scenario.actuator_tau": [0.005]},
                  _paper_rhs(c=0.15), 2, [0.005]),
    "paper_substeps": ("plasma_torch", ROOT / "derivation" / "plasma_torch.toml", 2.0, "adaptive",
                       {"true_plant.c": 0.2, "scenario.delay": 1, "scenario.actuator_tau": [0.003],
                        "scenario.plant_substeps": 3}, _paper_rhs(c=0.2), 1, [0.003]),
    "pendulum_delay": ("pendulum", SPECS / "pendulum.toml", 2.0, "fixed",
                       {"true_plant.k": 5.0, "scenario.delay": 3}, _pendulum_rhs(k=5.0), 3, None),
    "dcmotor_L": ("dcmotor", SPECS / "dcmotor.toml", 2.0, "adaptive",
                  {"true_plant.L": 0.5, "true_plant.kc": 0.1, "scenario.actuator_tau": [0.01]},
                  _dcmotor_rhs(L=0.5, kc=0.1), 0, [0.01]),
    "coupled4_all": ("coupled4", SPECS / "coupled4.toml", 2.0, "adaptive",
                     {"true_plant.k1": 0.9, "scenario.delay": 1, "scenario.actuator_tau": [0.004, 0.008]},
                     _coupled4_rhs(k1=0.9), 1, [0.004, 0.008]),
}  # fmt: skip


def _artifacts(name: str, spec: Path, base: Path) -> str:
    from smcgen.build.pipeline import generate

    text = spec.read_text().replace("t_final = 20.0", "t_final = 2.0").replace("t_final = 4.0", "t_final = 2.0")
    text = text.replace("t_final = 5.0", "t_final = 2.0")
    path = base / f"{name}.toml"
    path.write_text(text)
    generate(path, base / name, quiet=True)
    return str(base / name)


@pytest.fixture(scope="module")
def arts(tmp_path_factory):
    from smcgen.runtime.loader import load_artifacts

    # one part per spec: the xdist workers share the four generations out instead of one making them all
    specs = {r[0]: r[1] for r in RUNS.values()}
    parts = [functools.partial(_artifacts, name, spec) for name, spec in specs.items()]
    folders = run_split(tmp_path_factory, "true_plant_artifacts", parts)
    return {name: load_artifacts(folder) for name, folder in zip(specs, folders, strict=True)}


def _mine(key: str) -> dict:
    name, _, t_final, law, _, rhs, delay, tau = RUNS[key]
    case = CASES[name]
    scen = dict(case.scenarios["nominal"], t_final=t_final)
    scen["plant_substeps"] = RUNS[key][4].get("scenario.plant_substeps", 1)  # CONTRACT.md 5.5 with 5.8
    return simulate_true_plant(case.plant, case.ctrl, scen, rhs, delay, None if tau is None else np.array(tau), law)


@pytest.mark.parametrize("key", list(RUNS))
def test_true_plant_matches_independent(arts, key):
    from smcgen.engines.simulator import simulate

    name, _, _, law, ov, _, _, _ = RUNS[key]
    res = simulate(arts[name], "nominal", law, overrides=ov, engine="loop")
    ref = _mine(key)
    assert res.ok and ref["status"] == "ok"
    scale = np.maximum(np.abs(ref["x"]), 1e-3)
    np.testing.assert_allclose(res.x[:STRICT], ref["x"][:STRICT], rtol=1e-7, atol=1e-7 * scale[:STRICT].max())
    np.testing.assert_allclose(
        res.u[:STRICT], ref["u"][:STRICT], rtol=1e-7, atol=1e-7 * max(1.0, np.abs(ref["u"]).max())
    )
    close = np.flatnonzero(ref["margin"] < MARGIN_MIN)
    stop = int(close[0]) if close.size else len(ref["t"])
    assert stop > STRICT
    np.testing.assert_allclose(res.x[:stop], ref["x"][:stop], rtol=1e-6, atol=1e-6 * scale[:stop].max())
    if not close.size:
        np.testing.assert_allclose(res.x_final, ref["x_final"], rtol=1e-6, atol=1e-6 * scale.max())
    # the model's run differs: the controller did not see the true plant
    base = simulate(arts[name], "nominal", law, engine="loop")
    assert not np.array_equal(base.x, res.x)


@pytest.mark.parametrize("key", ["paper_all", "paper_substeps", "coupled4_all", "dcmotor_L"])
def test_engines_agree_bitwise(arts, key):
    from smcgen.engines.simulator import simulate

    name, _, _, law, ov, _, _, _ = RUNS[key]
    a = simulate(arts[name], "nominal", law, overrides=ov, engine="loop")
    b = simulate(arts[name], "nominal", law, overrides=ov, engine="fused")
    for f in ("x", "x_final", "u", "s", "sigma", "vhat"):
        assert np.array_equal(getattr(a, f), getattr(b, f)), f
    sa, sb = a.summary(), b.summary()
    for k in ("engine", "wall_s_per_run"):
        sa.pop(k), sb.pop(k)
    assert sa == sb and sa["plant"]["delay"] == RUNS[key][6]


def test_without_the_keys_the_run_is_the_model(arts):
    """true_plant equal to the model, delay 0: the same bits as no key (and a plant.<name> moves both)."""
    from smcgen.engines.simulator import simulate

    art = arts["plasma_torch"]
    base = simulate(art, "nominal", "adaptive", engine="fused")
    same = simulate(art, "nominal", "adaptive", overrides={"true_plant.c": 0.1, "scenario.delay": 0}, engine="fused")
    assert np.array_equal(base.x, same.x) and np.array_equal(base.u, same.u)
    # plant.c changes the model and the plant: the controller cancels it; true_plant.c the plant alone
    both = simulate(art, "nominal", "adaptive", overrides={"plant.c": 0.6}, engine="fused")
    alone = simulate(art, "nominal", "adaptive", overrides={"true_plant.c": 0.6}, engine="fused")
    assert not np.array_equal(both.x, alone.x)


def test_delay_shifts_the_input(arts):
    """With delay D and a linear-in-u plant, the first D samples see u = 0: x_1 is the unforced RK4 step."""
    from smcgen.engines.simulator import simulate

    art = arts["pendulum"]
    res = simulate(art, "nominal", "fixed", overrides={"scenario.delay": 3}, engine="loop")
    ref = simulate_true_plant(CASES["pendulum"].plant, CASES["pendulum"].ctrl,
                              dict(CASES["pendulum"].scenarios["nominal"], t_final=2.0), None, 3, None, "fixed")  # fmt: skip
    np.testing.assert_allclose(res.x[:4], ref["x"][:4], rtol=1e-12, atol=1e-14)
    zero = simulate_true_plant(CASES["pendulum"].plant, CASES["pendulum"].ctrl,
                               dict(CASES["pendulum"].scenarios["nominal"], t_final=2.0, u_max=[1e-300]), None, 0,
                               None, "fixed")  # fmt: skip
    np.testing.assert_allclose(res.x[:4], zero["x"][:4], rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"true_plant.nope": 1.0}, "true_plant.nope"),
        ({"scenario.delay": -1}, "delay"),
        ({"scenario.delay": 1.5}, "delay"),
        ({"scenario.actuator_tau": [0.0]}, "actuator_tau"),
        ({"scenario.actuator_tau": [0.1, 0.2]}, "actuator_tau"),
        ({"true_plant.c": "x"}, "true_plant.c"),
    ],
)
def test_bad_values_refused(arts, overrides, message):
    from smcgen.core.errors import SpecError
    from smcgen.engines.simulator import simulate

    with pytest.raises(SpecError, match=message):
        simulate(arts["plasma_torch"], "nominal", "adaptive", overrides=overrides)


# --------------------------------------------------------------------------- CONTRACT.md 5.9


@pytest.mark.parametrize("key", ["paper_c", "pendulum_delay", "coupled4_all"])
def test_verdict_matches_independent(arts, key):
    from smcgen.engines.simulator import simulate

    name, _, _, law, ov, _, _, _ = RUNS[key]
    res = simulate(arts[name], "nominal", law, overrides=ov, engine="fused")
    ref = _mine(key)
    err = ref["x"] - ref["x_ref"]
    for window in (None, 0.5):
        for fraction in (0.05, 0.5):
            from smcgen.core.metrics import verdict as theirs

            got = theirs(
                res.t, res.error, res.final_error, res.status, res.dt, res.states, None, None, fraction, window
            )
            want = verdict(ref["dt"], err, ref["x_final"] - ref["x_ref_final"], ref["status"], None, None, fraction,
                           window)  # fmt: skip
            assert got["verdict"] == want, (window, fraction, got)


def test_verdict_cases():
    from smcgen.core.metrics import verdict as v

    t = np.arange(100) * 0.1
    decay = np.exp(-t)[:, None] * np.array([[1.0, -0.5]])
    out = v(t, decay, decay[-1] * np.exp(-0.1), "ok", 0.1, ["a", "b"])
    assert out["verdict"] == "settled" and out["per_state"]["a"]["overshoot"] == 0.0
    assert out["per_state"]["a"]["settling_time"] == pytest.approx(3.0)  # e^-t <= 0.05 from t = 3.0 on
    grow = np.exp(t / 2)[:, None] * np.array([[1.0, 1.0]])
    assert v(t, grow, grow[-1], "ok", 0.1, ["a", "b"])["verdict"] == "diverged"
    osc = np.cos(3 * t)[:, None] * np.array([[1.0, 1.0]])
    out = v(t, osc, osc[-1], "ok", 0.1, ["a", "b"])
    assert out["verdict"] == "not settled" and out["per_state"]["a"]["overshoot"] > 0.9
    # an absolute band wide enough settles it; scales change the default band
    assert v(t, osc, osc[-1], "ok", 0.1, ["a", "b"], band=[1.1, 1.1])["verdict"] == "settled"
    assert v(t, osc, osc[-1], "ok", 0.1, ["a", "b"], scales=[100.0, 100.0])["verdict"] == "settled"
    assert v(t, osc, osc[-1], "failed: u1 is nan at sample 3", 0.1, ["a", "b"])["verdict"] == "failed"
    bound = "failed: state a is beyond the state bound 1e+08 at sample 9"
    assert v(t, osc, osc[-1], bound, 0.1, ["a", "b"])["verdict"] == "diverged"


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``smcgen ARGS`` in this process (the exit status, stdout and stderr a process would give)."""
    return smcgen_cli(*args, cwd=cwd)


def test_motor_verdicts_via_cli(tmp_path):
    """The motor with an inverted-pendulum load: nominal settles, |V| <= 0.5 V does not (exit 1 with --require)."""
    spec = SPECS / "motor_pendulum.toml"
    art = tmp_path / "art"
    ok = _cli("simulate", str(spec), "--artifacts", str(art), "-o", str(tmp_path / "nom"), "--require", "settled",
              "--engine", "fused", cwd=tmp_path)  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    assert "verdict settled" in ok.stdout
    s = json.loads((tmp_path / "nom" / "summary.json").read_text())
    assert s["verdict"] == "settled" and set(s["per_state"]) == {"theta", "omega", "alpha"}
    bad = _cli("simulate", str(spec), "--artifacts", str(art), "--scenario", "saturated", "-o", str(tmp_path / "sat"),
               "--require", "settled", "--engine", "fused", cwd=tmp_path)  # fmt: skip
    assert bad.returncode == 1, bad.stderr
    assert "verdict not settled" in bad.stdout and "--require settled" in bad.stderr
    s = json.loads((tmp_path / "sat" / "summary.json").read_text())
    assert s["verdict"] == "not settled" and s["status"] == "ok" and s["final_state"][0] > 2.0
    # without --require the same run exits 0 (the verdict is reported, not enforced)
    plain = _cli("simulate", str(spec), "--artifacts", str(art), "--scenario", "saturated", "-o", str(tmp_path / "s2"),
                 "--engine", "fused", cwd=tmp_path)  # fmt: skip
    assert plain.returncode == 0, plain.stderr


def test_fixed_law_premise_is_a_design_check(tmp_path):
    """verify: v >= max |w| on the samples for law "fixed" (fails, kind design); a warning where fixed is a baseline."""
    text = (SPECS / "pendulum.toml").read_text()
    assert "v = 0.5" in text
    bad = tmp_path / "v0.toml"
    bad.write_text(text.replace("v = 0.5", "v = 0.0"))
    out = _cli("verify", str(bad), "--json", cwd=tmp_path)
    assert out.returncode == 1, out.stderr
    (chk,) = [c for c in json.loads(out.stdout)["checks"] if c["name"] == "fixed_gain_premise_13"]
    assert chk["kind"] == "design" and not chk["passed"] and "max |w| = 0.4" in chk["detail"]
    good = _cli("verify", str(SPECS / "pendulum.toml"), "--json", cwd=tmp_path)
    (chk,) = [c for c in json.loads(good.stdout)["checks"] if c["name"] == "fixed_gain_premise_13"]
    assert chk["passed"] and chk["status"] == "pass"
    # the paper's abrupt change (7.5) exceeds v = 0.2; its law is adaptive: a warning, verify passes
    man = json.loads((ROOT / "generated" / "plasma_torch" / "manifest.json").read_text())
    (chk,) = [c for c in man["checks"] if c["name"] == "fixed_gain_premise_13"]
    assert chk["status"] == "warning" and chk["passed"]


@pytest.mark.parametrize(
    ("key", "law"),
    [("paper_all", "adaptive"), ("coupled4_all", "adaptive"), ("pendulum_delay", "fixed"), ("dcmotor_L", "adaptive")],
)
def test_closed_loop_iosys_carries_the_true_plant(arts, key, law):
    """python-control's run of closed_loop_iosys with the true plant, delay and actuator is simulate's x_k."""
    import control as ct

    from smcgen.control import closed_loop_iosys
    from smcgen.engines.simulator import simulate

    name, _, _, _, ov, _, delay, tau = RUNS[key]
    ov = {**ov, "scenario.t_final": 0.3}
    art = arts[name]
    sys_, x0 = closed_loop_iosys(art, law, "nominal", ov)
    res = simulate(art, "nominal", law, overrides=ov)
    out = ct.input_output_response(sys_, res.dt * np.arange(len(res.t) + 1), 0, x0)
    X = np.vstack([res.x, res.x_final]).T
    np.testing.assert_allclose(out.outputs, X, rtol=1e-9, atol=1e-12)
    assert list(sys_.output_labels) == list(art.manifest.states)
    inputs = art.manifest["inputs"]
    extra = [lab for lab in sys_.state_labels if lab.startswith("plant_") and "_delay" in lab]
    assert len(extra) == delay * art.m and (not delay or extra[0] == f"plant_{inputs[0]}_delay1")
    assert any(lab.endswith("_actuator") for lab in sys_.state_labels) == (tau is not None)


def test_robustness_study_margin_and_verdicts(arts, tmp_path):
    """The worked example's module on a small grid: margin <= 1 exactly where the verdict is settled."""
    from smcgen.apps.paper.robustness import Grid, write_robustness

    grid = Grid(a=(5.0, 60.0), c=(0.1, 2.0), delay=(0, 2), tau=(0.0, 0.01))
    data = write_robustness(tmp_path, arts["plasma_torch"], grid)
    assert (tmp_path / "robustness.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    saved = json.loads((tmp_path / "robustness.json").read_text())
    assert saved["runs"] == 8 and [p["x"] for p in saved["panels"]] == ["c", "actuator_tau"]
    cells = [c for p in saved["panels"] for c in p["cells"]]
    assert len(cells) == 8
    for c in cells:
        assert (c["margin"] <= 1.0) == (c["verdict"] == "settled"), c
    assert data["model"]["c"] == 0.1


def test_default_tune_of_the_motor_settles_and_beats_the_baseline(tmp_path):
    """issue 22: the default objective (states by their scales) on the motor; robust over true-plant draws."""
    spec = SPECS / "motor_pendulum.toml"
    common = ["--vary", "mu,F", "--samples", "4", "--x0-spread", "0.1", "--workers", "1", "--no-progress",
              "--max-evaluations", "40", "--artifacts", str(tmp_path / "art")]  # fmt: skip
    out = _cli("tune", str(spec), *common, "-o", str(tmp_path / "t1"), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    tj = json.loads((tmp_path / "t1" / "tune.json").read_text())
    assert tj["objective"].startswith("iae_scaled / iae_scaled_0")
    assert tj["tuned"]["metrics"]["nominal"]["verdict"] == "settled"
    assert tj["heldout"]["tuned"] < tj["heldout"]["baseline"] == pytest.approx(2.0)
    assert tj["heldout"]["settled"]["tuned"] == 4
    assert "tuned verdicts: nominal settled" in out.stdout
    tuned = (tmp_path / "t1" / "tuned.toml").read_text()
    assert 'name = "motor_pendulum_tuned"' in tuned and "# smcgen tune: was 20" in tuned
    # robust: the plant's mgl and b drawn, the worst draw's objective
    rob = _cli("tune", str(spec), *common, "--true-plant", "mgl=0.15:0.3,b=0.0005:0.003", "--worst-case", "-o",
               str(tmp_path / "t2"), cwd=tmp_path)  # fmt: skip
    assert rob.returncode == 0, rob.stderr
    tj = json.loads((tmp_path / "t2" / "tune.json").read_text())
    assert tj["draws"]["true_plant"] == {"mgl": [0.15, 0.3], "b": [0.0005, 0.003]} and tj["draws"]["worst_case"]
    assert tj["heldout"]["settled"]["tuned"] >= tj["heldout"]["settled"]["baseline"]
    assert tj["tuned"]["objective"] <= tj["baseline"]["objective"]
    bad = _cli("tune", str(spec), "--vary", "mu", "--true-plant", "mgl=0.1:0.2", "-o", str(tmp_path / "t3"),
               "--artifacts", str(tmp_path / "art"), cwd=tmp_path)  # fmt: skip
    assert bad.returncode == 2 and "--samples" in bad.stderr


def test_sweep_varies_the_true_plant_and_counts_verdicts(arts, tmp_path):
    """--vary true_plant.c in a sweep: the plant alone changes (different results), verdicts counted."""
    spec = tmp_path / "plasma_torch.toml"
    spec.write_text((ROOT / "derivation" / "plasma_torch.toml").read_text().replace("t_final = 20.0", "t_final = 2.0"))
    art = arts["plasma_torch"].folder
    out = _cli("sweep", str(spec), "--artifacts", str(art), "--samples", "4", "--vary", "true_plant.c=0:3",
               "--workers", "1", "--no-progress", "-o", str(tmp_path / "sw"), cwd=tmp_path)  # fmt: skip
    assert out.returncode == 0, out.stderr
    sw = json.loads((tmp_path / "sw" / "sweep.json").read_text())
    assert sum(sw["verdicts"].values()) == 4 and "verdicts: " in out.stdout
    rows = (tmp_path / "sw" / "runs.csv").read_text().splitlines()
    assert rows[0].startswith("run,true_plant.c,status,verdict")
    iae = {r.split(",")[rows[0].split(",").index("iae")] for r in rows[1:]}
    assert len(iae) == 4  # the controller no longer cancels what changed


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        ("true_plant = { q = 1.0 }", "scenario.nominal.true_plant.q: not a plant parameter"),
        ("delay = -2", "scenario.nominal.delay: expected an integer >= 0"),
        ("actuator_tau = [0.0]", "scenario.nominal.actuator_tau[0]: expected a positive number"),
        ("settle = { band = [0.1, 0.1] }", "scenario.nominal.settle.band: expected 3 numbers"),
        ("settle = { fraction = 2.0 }", "scenario.nominal.settle.fraction: expected a number in (0, 1]"),
        ("settle = { window = 50.0 }", "scenario.nominal.settle.window: expected at most t_final"),
        ("settle = { bands = 1 }", "scenario.nominal.settle: unknown key 'bands'"),
    ],
)
def test_bad_scenario_keys_are_one_message(tmp_path, edit, needle):
    text = (ROOT / "derivation" / "plasma_torch.toml").read_text()
    spec = tmp_path / "bad.toml"
    spec.write_text(
        text.replace('disturbance = ["0.2*sin(1.5*pi*t)"]\n', f'disturbance = ["0.2*sin(1.5*pi*t)"]\n{edit}\n', 1)
    )
    out = _cli("verify", str(spec), cwd=tmp_path)
    assert out.returncode == 2 and needle in out.stderr and "Traceback" not in out.stderr, out.stderr


def test_settle_table_and_scales_set_the_verdict(tmp_path):
    """[scenario.X.settle] and [plant] scales from the spec reach summary.json (bands, window)."""
    text = (SPECS / "pendulum.toml").read_text().replace("t_final = 4.0", "t_final = 2.0")
    text = text.replace('dynamics = ["om", "-k*sin(th) - d*om + u + w"]',
                        'dynamics = ["om", "-k*sin(th) - d*om + u + w"]\nscales = [1.0, 2.0]')  # fmt: skip
    assert "scales = [1.0, 2.0]" in text
    spec = tmp_path / "p.toml"
    spec.write_text(text + '\n[scenario.wide]\nt_final = 2.0\ndt = 0.001\nx0 = [0.6, 0.0]\n'
                    'disturbance = ["0.3*sin(2*t) + 0.1"]\nsettle = { band = [0.5, 0.5], window = 0.5 }\n')  # fmt: skip
    for scen, band, window in (("nominal", [0.05, 0.1], 0.2), ("wide", [0.5, 0.5], 0.5)):
        out = _cli("simulate", str(spec), "--scenario", scen, "-o", str(tmp_path / scen), "--artifacts",
                   str(tmp_path / "art"), cwd=tmp_path)  # fmt: skip
        assert out.returncode == 0, out.stderr
        s = json.loads((tmp_path / scen / "summary.json").read_text())
        assert [s["per_state"][k]["band"] for k in ("th", "om")] == pytest.approx(band)
        assert s["settle_window"] == pytest.approx(window) and s["inputs"] == ["u"]
