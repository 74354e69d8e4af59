"""``smcgen export`` targets (CONTRACT.md 5.12): FMI 2.0 FMUs checked with fmpy (an independent FMI
implementation), single precision, the Cortex-M4F self-test under QEMU, x1_ref latching, MISRA checks
of the wrapper.  Each tool-dependent test skips with a message where its tool is missing; .ci/run
installs them, so CI runs them all."""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import PAPER_SPEC, ROOT, needs_cc, run_once, shared_artifacts, smcgen_run
from smcgen.apps.export import export_controller
from smcgen.apps.export_targets import (
    FMU_MISRA_EXCEPTIONS,
    MISRA_EXCEPTIONS,
    SINGLE_U_TOLERANCE,
    misra_findings,
    single_precision,
)
from smcgen.core.errors import SmcgenIOError, SpecError
from smcgen.engines.simulator import band_limited_noise, simulate

pytestmark = needs_cc
CC = shutil.which(os.environ.get("CC", "cc")) or "cc"

try:
    import fmpy  # noqa: F401

    HAS_FMPY = True
except ImportError:
    HAS_FMPY = False
needs_fmpy = pytest.mark.skipif(not HAS_FMPY, reason="fmpy is not installed (pip install fmpy; .ci/run installs it)")
HAS_ARM = all(shutil.which(t) for t in ("arm-none-eabi-gcc", "arm-none-eabi-size", "qemu-system-arm"))
needs_arm = pytest.mark.skipif(
    not HAS_ARM,
    reason="arm-none-eabi-gcc or qemu-system-arm missing (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi "
    "qemu-system-arm; .ci/run installs them)",
)
needs_cppcheck = pytest.mark.skipif(
    shutil.which("cppcheck") is None, reason="cppcheck missing (apt-get install cppcheck; .ci/run installs it)"
)
P = "plasma_torch_adaptive"


@pytest.fixture(scope="module")
def fmus(paper_artifacts, tmp_path_factory):
    """One export with --fmu of the paper's noisy scenario with an actuator limit and two plant sub-steps
    (every part of the closed-loop FMU), and one of the nominal scenario as the spec writes it."""
    if not HAS_FMPY:
        pytest.skip("fmpy is not installed")
    ov = {"scenario.u_max": [20.0], "scenario.plant_substeps": 2, "scenario.t_final": 4.0}

    def build(base: Path) -> tuple[Path, Path]:
        nominal = export_controller(paper_artifacts, base / "nominal", "adaptive", fmu=True)
        return nominal, export_controller(paper_artifacts, base / "limited", "adaptive", "noise", ov, fmu=True)

    # once per session: the xdist workers that run tests of this module share the two exports (conftest)
    nominal, limited = run_once(tmp_path_factory, "export_targets_fmus", build)
    return nominal, limited, ov


def _slave(fmu: Path, where: Path):
    """An instantiated, initialised FMU2 co-simulation slave of ``fmu``, unzipped into ``where`` (the test's own
    folder: fmpy's ``extract`` without one makes a temporary folder nobody removes)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(str(fmu))
    unzipped = extract(str(fmu), unzipdir=str(where / f"{fmu.stem}-unzipped"))
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipped, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="t")  # fmt: skip
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    return md, {v.name: v.valueReference for v in md.modelVariables}, s


@needs_fmpy
def test_fmus_pass_fmpy_validation(fmus):
    from fmpy import read_model_description
    from fmpy.validation import validate_fmu

    nominal, limited, _ = fmus
    for folder in (nominal, limited):
        for f in json.loads((folder / "export.json").read_text())["fmu"]["files"]:
            assert validate_fmu(str(folder / f)) == [], f
    md = read_model_description(str(nominal / f"{P}.fmu"))
    v = {x.name: x for x in md.modelVariables}
    assert [x.name for x in md.modelVariables if x.causality == "input"] == ["x", "y", "z"]
    outs = [x.name for x in md.modelVariables if x.causality == "output"]
    assert outs == ["u", "s1", "sigma1", "vhat", "mode", "guard_engaged", "switched"]
    assert v["mu"].variability == "tunable" and float(v["mu"].start) == 150.0
    assert v["P[1,2]"].causality == "parameter" and v["F[1,2]"].causality == "parameter"
    assert v["plant.a"].start is not None and "reference.G[1,1]" in v and "super_twisting.k2" in v
    assert v["dt"].variability == "fixed" and md.coSimulation.canHandleVariableCommunicationStepSize is False
    assert md.defaultExperiment.stepSize == "0.001"
    # every entry of p is one parameter, in p's order
    npar = sum(e["size"] for e in json.loads((nominal / "export.json").read_text())["parameters"])
    params = [x for x in md.modelVariables if x.causality == "parameter" and x.name != "dt"]
    assert len(params) == npar
    limited_md = read_model_description(str(limited / f"{P}.fmu"))
    assert {"scenario.u_max[1]", "scenario.du_max[1]"} <= {x.name for x in limited_md.modelVariables}


@needs_fmpy
def test_controller_fmu_replays_simulate(fmus, paper_artifacts, tmp_path):
    """fmpy drives the controller FMU with simulate's measurements (noise included): simulate's u and log."""
    _, limited, ov = fmus
    sim = simulate(paper_artifacts, "noise", "adaptive", overrides=ov)
    N = len(sim.t)
    y = sim.x + band_limited_noise(N, 3, 1e-3, 1e-4, 0.01, seed=1)
    md, vr, s = _slave(limited / f"{P}.fmu", tmp_path)
    ins = [vr[n] for n in ("x", "y", "z")]
    outs = [vr[n] for n in ("u", "s1", "sigma1", "vhat", "mode", "ucmd1")]
    got = []
    for k in range(N):
        s.setReal(ins, list(y[k]))
        got.append(s.getReal(outs))  # u_k before doStep(t_k, dt)
        assert s.getReal(outs[:1]) == got[-1][:1]  # reading again does not advance anything
        s.doStep(k * 1e-3, 1e-3)
    got = np.array(got)
    want = np.column_stack([sim.u, sim.s, sim.sigma, sim.vhat, sim.mode, sim.u_cmd])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    assert np.array_equal(got, want)  # the same generated C: the same bits
    assert np.any(sim.u[:, 0] != sim.u_cmd[:, 0])  # the limit is active
    s.terminate()
    s.freeInstance()


@needs_fmpy
def test_controller_fmu_under_simulate_fmu_holds_u_over_the_step(fmus, paper_artifacts):
    """fmpy.simulate_fmu applies y_k at t_k, steps, and records at t_k+1 before applying y_k+1: it sees u_k
    held over the step (zero-order hold), next to the y_k it came from."""
    from fmpy import simulate_fmu

    nominal, _, _ = fmus
    sim = simulate(paper_artifacts, "nominal", "adaptive")
    N = 1500
    inp = np.zeros(N, dtype=[("time", "f8"), ("x", "f8"), ("y", "f8"), ("z", "f8")])
    inp["time"] = np.arange(N) * 1e-3
    for i, name in enumerate("xyz"):
        inp[name] = sim.x[:N, i]
    res = simulate_fmu(str(nominal / f"{P}.fmu"), stop_time=(N - 1) * 1e-3, step_size=1e-3, output_interval=1e-3,
                       input=inp, output=["u", "x", "sigma1"])  # fmt: skip
    assert res["u"][0] == sim.u[0, 0]
    np.testing.assert_allclose(res["u"][1:], sim.u[: N - 1, 0], rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["sigma1"][1:], sim.sigma[: N - 1, 0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(res["x"][1:], sim.x[: N - 1, 0])


@needs_fmpy
def test_controller_fmu_parameter_is_tunable(fmus, paper_artifacts, tmp_path):
    from fmpy.fmi1 import FMICallException

    nominal, _, _ = fmus
    md, vr, s = _slave(nominal / f"{P}.fmu", tmp_path)
    s.setReal([vr["mu"]], [100.0])
    sim = simulate(paper_artifacts, "nominal", "adaptive", overrides={"mu": 100.0})
    for k in range(50):
        s.setReal([vr[n] for n in ("x", "y", "z")], list(sim.x[k]))
        assert s.getReal([vr["u"]])[0] == sim.u[k, 0]
        s.doStep(k * 1e-3, 1e-3)
    with pytest.raises(FMICallException):
        s.doStep(0.05, 0.002)  # the FMU's only step is dt
    s.freeInstance()


@needs_fmpy
@pytest.mark.parametrize("which", ["nominal", "limited"])
def test_closed_loop_fmu_matches_simulate(fmus, paper_artifacts, which):
    """fmpy.simulate_fmu on the closed-loop FMU reproduces simulate's trajectory (and smcgen simulate's csv)."""
    from fmpy import simulate_fmu

    nominal, limited, ov = fmus
    folder, scen, overrides = (nominal, "nominal", None) if which == "nominal" else (limited, "noise", ov)
    sim = simulate(paper_artifacts, scen, "adaptive", overrides=overrides)
    res = simulate_fmu(str(folder / f"{P}_closed_loop.fmu"), stop_time=float(len(sim.t)) * 1e-3, step_size=1e-3,
                       output_interval=1e-3, output=["x", "y", "z", "u", "sigma1", "vhat", "mode"])  # fmt: skip
    X = np.column_stack([res["x"], res["y"], res["z"]])
    assert len(X) == len(sim.t) + 1
    np.testing.assert_allclose(X[:-1], sim.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(X[-1], sim.x_final, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res["u"][:-1], sim.u[:, 0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(res["sigma1"][:-1], sim.sigma[:, 0], rtol=1e-12, atol=1e-12)
    assert np.array_equal(res["mode"][:-1], sim.mode)


@needs_fmpy
def test_closed_loop_fmu_matches_the_cli(fmus, paper_artifacts, tmp_path):
    from fmpy import simulate_fmu

    nominal, _, _ = fmus
    out = tmp_path / "sim"
    smcgen_run([sys.executable, "-m", "smcgen", "simulate", str(PAPER_SPEC), "--artifacts",
                    str(paper_artifacts.folder), "--set", "scenario.t_final=2.0", "-o", str(out)],
                   check=True, capture_output=True)  # fmt: skip
    csv = np.genfromtxt(out / "trajectory.csv", delimiter=",", names=True)
    res = simulate_fmu(str(nominal / f"{P}_closed_loop.fmu"), stop_time=2.0, step_size=1e-3, output_interval=1e-3,
                       output=["x", "y", "z", "u"])  # fmt: skip
    for name in ("x", "y", "z", "u"):
        np.testing.assert_allclose(res[name][:-1], csv[name if name != "u" else "u1"], rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------ single precision


def test_single_precision_rewrite():
    code = "a0=1.5000000000000000e+00;\na1=sin(a0); a2=pow(a1,a0); x=casadi_fabs(a3)+fabs (a4)+2.+.5+1e-3;\n"
    code += "#if __STDC_VERSION__ < 199901L\ny[1]=a10;"
    out = single_precision(code)
    assert "1.5000000000000000e+00f" in out and "sinf(a0)" in out and "powf(a1,a0)" in out
    assert "casadi_fabs(a3)" in out and "fabsf (a4)" in out and "2.f" in out and ".5f" in out and "1e-3f" in out
    assert "199901L" in out and "y[1]=a10" in out


@pytest.fixture(scope="module")
def single_host(paper_artifacts, tmp_path_factory):
    fmu = HAS_FMPY
    return run_once(  # once per session (conftest)
        tmp_path_factory,
        "export_targets_single",
        lambda base: export_controller(paper_artifacts, base / "e", "adaptive", precision="single", fmu=fmu),
    )


@needs_fmpy
def test_single_precision_controller_fmu(single_host, paper_artifacts, tmp_path):
    """The FMU of a single-precision export runs the float controller (its interface stays fmi2Real)."""
    sim = simulate(paper_artifacts, "nominal", "adaptive")
    md, vr, s = _slave(single_host / f"{P}.fmu", tmp_path)
    got = []
    for k in range(300):
        s.setReal([vr[n] for n in ("x", "y", "z")], list(sim.x[k]))
        got.append(s.getReal([vr["u"]])[0])
        s.doStep(k * 1e-3, 1e-3)  # dt = 0.001 although the controller holds it as the float 0.001f
    s.freeInstance()
    err = np.max(np.abs(np.array(got) - sim.u[:300, 0])) / max(1.0, np.max(np.abs(sim.u[:300, 0])))
    assert 0 < err <= SINGLE_U_TOLERANCE


def test_single_precision_compiles_with_double_promotion_errors(single_host, paper_artifacts):
    out = single_host
    text = (out / f"{P}_casadi.c").read_text() + (out / f"{P}.c").read_text()
    assert "#define casadi_real float" in (out / f"{P}_casadi.h").read_text()
    assert not re.search(r"(?<![\w.])\d+\.\d*(?:[eE][+-]?\d+)?(?![\w.f])", text)  # every literal a float
    assert len(re.findall(r"\d+\.\d*(?:e[+-]\d+)?f", text)) > 10  # and there are some
    assert not re.search(r"\b(sin|cos|exp|pow|fabs|sqrt|tanh|log|fmin|fmax)\s*\(", text)
    flags = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion", "-Wno-unused-parameter"]
    r = subprocess.run([CC, *flags, "-O2", f"{P}.c", f"{P}_casadi.c", "example_main.c", "-lm", "-o", "ctrl"],
                       cwd=out, capture_output=True, text=True, check=False)  # fmt: skip
    assert r.returncode == 0, r.stderr
    # the float controller on the nominal run's first measurements: u within the stated tolerance of double
    sim = simulate(paper_artifacts, "nominal", "adaptive")
    text_in = "\n".join(" ".join(repr(float(v)) for v in row) for row in sim.x[:500]) + "\n"
    got = subprocess.run([str(out / "ctrl")], input=text_in, capture_output=True, text=True, check=True)
    u = np.loadtxt(got.stdout.splitlines(), ndmin=2)[:, 0]
    err = np.max(np.abs(u - sim.u[:500, 0])) / max(1.0, np.max(np.abs(sim.u[:500, 0])))
    assert 0 < err <= SINGLE_U_TOLERANCE  # float, not double, and close


def test_single_precision_closed_loop_on_the_host(single_host, paper_artifacts):
    chk = json.loads((single_host / "export.json").read_text())["single_precision_check"]
    assert chk["same_verdict"] and chk["double"]["settled"]
    sim = simulate(paper_artifacts, "nominal", "adaptive")
    assert chk["double"]["final_state"] == sim.x_final.tolist()
    assert 0 < chk["max_abs_state_deviation"] < 1e-4
    assert abs(chk["single"]["iae"] - chk["double"]["iae"]) / chk["double"]["iae"] < 1e-4


def test_host_closed_loop_harness_in_double_is_simulate(paper_artifacts, tmp_path):
    """The harness of the single-precision check, run with the double export, is simulate to 1e-12."""
    from smcgen.apps.export_targets import host_closed_loop
    from smcgen.engines.simulator import _disturbance_grid

    out = export_controller(paper_artifacts, tmp_path / "d", "adaptive")
    files = {f.name: f.read_bytes() for f in out.iterdir()}
    rv = paper_artifacts.resolve("adaptive", "nominal")
    N = 3000
    W = _disturbance_grid(paper_artifacts, paper_artifacts.scenario("nominal"), N, 1e-3)
    (tmp_path / "w").mkdir()
    X, U = host_closed_loop(files, P, paper_artifacts.manifest, 1, np.asarray(W), np.zeros((N, 3)),
                            np.array([0.4, 0.2, 0.2]), rv.p, 1e-3, False, tmp_path / "w")  # fmt: skip
    sim = simulate(paper_artifacts, "nominal", "adaptive")
    np.testing.assert_allclose(X[:N], sim.x[:N], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(U[:, 0], sim.u[:N, 0], rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------ Cortex-M4F under QEMU


@pytest.fixture(scope="module", params=["double", "single"])
def m4(request, paper_artifacts, tmp_path_factory):
    if not HAS_ARM:
        pytest.skip("arm-none-eabi-gcc or qemu-system-arm missing")

    def build(base: Path) -> Path:
        return export_controller(paper_artifacts, base / request.param, "adaptive", precision=request.param,
                                 target="cortex-m4")  # fmt: skip

    return request.param, run_once(tmp_path_factory, f"export_targets_m4_{request.param}", build)  # once per session


@needs_arm
def test_cortex_m4_selftest_under_qemu(m4):
    precision, out = m4
    rec = json.loads((out / "export.json").read_text())["targets"]["cortex-m4"]
    assert rec["precision"] == precision and rec["selftest"]["passed"]
    tol = 1e-9 if precision == "double" else SINGLE_U_TOLERANCE
    assert rec["selftest"]["max_rel_u_error"] <= tol == rec["selftest"]["tolerance_rel"]
    for key in ("text_bytes", "data_bytes", "bss_bytes", "stack_bytes"):
        assert isinstance(rec[key], int) and rec[key] >= 0
    assert (
        rec["text_bytes"] > 1000 and rec["bss_bytes"] > 100 and rec["stack_bytes"] >= rec["stack"]["static_bytes"] > 0
    )
    assert rec["stack"]["static_path"][0] == f"{P}_step"
    ps = rec["per_step"]
    assert "instructions" in ps["counted"] and 100 < ps["instructions_mean"] <= ps["instructions_max"]
    # the recorded command reruns the self-test (from any folder) and prints the contract's line
    res = subprocess.run(shlex.split(rec["selftest_command"]), cwd=out.parent, capture_output=True, text=True,
                         timeout=120)  # fmt: skip
    assert res.returncode == 0
    line = next(s for s in res.stdout.splitlines() if s.startswith("max_abs_u_error="))
    assert float(line.split("=")[1]) == rec["selftest"]["max_abs_u_error"]
    if precision == "single":
        assert rec["selftest"]["max_abs_u_error"] > 0  # float arithmetic, not double
        assert "-Wdouble-promotion" in (out / "export.json").read_text()


@needs_arm
def test_cortex_m4_missing_tool_is_an_environment_error(paper_artifacts, tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(SmcgenIOError, match=r"arm-none-eabi-gcc not found.*gcc-arm-none-eabi"):
        export_controller(paper_artifacts, tmp_path / "e", "adaptive", target="cortex-m4")
    assert not (tmp_path / "e").exists()  # nothing half-written


# ------------------------------------------------------------------ x1_ref, the CLI


def _spec_without_x1_ref(tmp_path: Path) -> Path:
    text = PAPER_SPEC.read_text()
    spec = tmp_path / "no_x1_ref.toml"
    spec.write_text(re.sub(r"(?m)^x1_ref = .*$", "", text).replace('name = "plasma_torch"', 'name = "plasma_nox"'))
    return spec


def test_x1_ref_latched_at_the_first_sample(tmp_path):
    from smcgen.build.pipeline import generate
    from smcgen.runtime.loader import load_artifacts

    generate(_spec_without_x1_ref(tmp_path), tmp_path / "art", quiet=True)
    art = load_artifacts(tmp_path / "art")
    out = export_controller(art, tmp_path / "latch", "adaptive", x1_ref="latch")
    rec = json.loads((out / "export.json").read_text())
    assert rec["x1_ref"] == "latched at the first sample"
    r = subprocess.run([CC, "-std=c99", "-O2", "plasma_nox_adaptive.c", "plasma_nox_adaptive_casadi.c", "example_main.c",
                        "-lm", "-o", "ctrl"], cwd=out, capture_output=True, text=True, check=False)  # fmt: skip
    assert r.returncode == 0, r.stderr
    # from another initial state than the scenario's: the latched controller is simulate's, whose default
    # x1_ref is that x0's x1 part; no scenario's x0 is built into the controller
    x0 = [0.3, -0.1, 0.5]
    sim = simulate(art, "nominal", "adaptive", x0=x0)
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in sim.x[:300]) + "\n"
    got = np.loadtxt(subprocess.run([str(out / "ctrl")], input=text, capture_output=True, text=True,
                                    check=True).stdout.splitlines(), ndmin=2)  # fmt: skip
    assert np.array_equal(got[:, 0], sim.u[:300, 0])
    plain = export_controller(art, tmp_path / "plain", "adaptive")
    assert json.loads((plain / "export.json").read_text())["x1_ref_from_x0"]


def test_x1_ref_latch_refused_where_the_spec_gives_it(paper_artifacts, tmp_path):
    with pytest.raises(SpecError, match="--x1-ref latch: x1_ref is given"):
        export_controller(paper_artifacts, tmp_path / "e", "adaptive", x1_ref="latch")
    assert not (tmp_path / "e").exists()


def test_cli_bad_precision_is_usage_error(tmp_path):
    r = smcgen_run([sys.executable, "-m", "smcgen", "export", str(PAPER_SPEC), "--precision", "half", "-o",
                        str(tmp_path / "x")], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 2 and "--precision" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


# ------------------------------------------------------------------ MISRA (cppcheck's addon) on the wrapper


@needs_cppcheck
@pytest.mark.parametrize("precision", ["double", "single"])
def test_wrapper_misra_findings_are_the_explained_exceptions(paper_artifacts, tmp_path, precision):
    """cppcheck --addon=misra on the wrapper (P.c with P.h; CasADi's generated code excluded): only the
    rules of MISRA_EXCEPTIONS, each explained; the count is printed for CI's log."""
    out = export_controller(paper_artifacts, tmp_path / "e", "adaptive", precision=precision)
    found = misra_findings(out, P)
    rules = sorted({f[2] for f in found})
    print(f"MISRA findings in the wrapper ({precision}): {len(found)}, rules {rules}")
    assert set(rules) <= set(MISRA_EXCEPTIONS), rules
    # the count docs/export.md gives for the paper's controller
    assert {r: sum(f[2] == r for f in found) for r in rules} == {"2.2": 2, "2.5": 25, "8.7": 3}
    for path, line, rule in found:
        text = (out / path).read_text().splitlines()[line - 1]
        if rule == "2.5":
            assert path.endswith(".h") and text.startswith("#define"), text
        if rule == "2.2":
            assert "_SZ_" in text and "+ 1]" in text, text
        if rule == "8.7":
            assert re.match(rf"(int|void) {P}_(reset|eval|commit|reference)\(", text), text


@needs_cppcheck
@needs_fmpy
def test_fmu_wrapper_misra_findings_are_the_explained_exceptions(fmus, tmp_path):
    """The FMI wrapper (fmu.c in the FMU's sources/): only the rules the FMI API brings, and P.h's."""
    import zipfile

    nominal, _, _ = fmus
    with zipfile.ZipFile(nominal / f"{P}.fmu") as z:
        z.extractall(tmp_path)
    found = misra_findings(tmp_path / "sources", P, "fmu.c")
    rules = sorted({f[2] for f in found})
    print(f"MISRA findings in the FMU wrapper: {len(found)}, rules {rules}")
    assert set(rules) <= set(FMU_MISRA_EXCEPTIONS), rules
    assert len(found) == 69  # docs/export.md
    assert {f[0] for f in found if f[2] in ("2.5", "2.2")} <= {f"{P}.h"}


@needs_arm
@needs_fmpy
def test_cli_all_targets_on_a_four_state_tracking_plant(tmp_path, tmp_path_factory):
    """smcgen export --precision single --target cortex-m4 --fmu --x1-ref latch on a 4-state, 2-input plant that
    tracks a reference (CONTRACT.md 5.2) and leaves x1_ref out: every record; the controller FMU gives the float
    controller's u within the stated tolerance; the closed-loop FMU (double) is simulate's trajectory."""
    from fmpy import simulate_fmu
    from fmpy.validation import validate_fmu

    spec = ROOT / "tests" / "specs" / "coupled4_track.toml"
    art = shared_artifacts(tmp_path_factory, spec)  # generated once per session (test_tracking.py uses them too)
    out = tmp_path / "c4"
    res = smcgen_run([sys.executable, "-m", "smcgen", "export", str(spec), "--artifacts", str(art.folder),
                          "--scenario", "track", "--precision", "single", "--target", "cortex-m4", "--fmu",
                          "--x1-ref", "latch", "-o", str(out)], capture_output=True, text=True)  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert "self-test passed" in res.stdout and "same verdict as double: True" in res.stdout
    P4 = "coupled4_track_adaptive"
    rec = json.loads((out / "export.json").read_text())
    t = rec["targets"]["cortex-m4"]
    assert (
        t["precision"] == "single" and t["selftest"]["passed"] and t["selftest_command"].startswith("qemu-system-arm")
    )
    assert rec["single_precision_check"]["same_verdict"] and rec["x1_ref"] == "latched at the first sample"
    assert rec["fmu"]["files"] == [f"{P4}.fmu", f"{P4}_closed_loop.fmu"]
    for f in rec["fmu"]["files"]:
        assert validate_fmu(str(out / f)) == [], f
    sim = simulate(art, "track", "adaptive")
    states = ["q1", "q2", "p1", "p2"]
    md, vr, s = _slave(out / f"{P4}.fmu", tmp_path)
    assert [v.name for v in md.modelVariables if v.causality == "output"][:2] == ["u1", "u2"]
    got = []
    for k in range(len(sim.t)):
        s.setReal([vr[n] for n in states], list(sim.x[k]))
        got.append(s.getReal([vr["u1"], vr["u2"]]))
        s.doStep(k * 1e-3, 1e-3)
    s.freeInstance()
    err = np.max(np.abs(np.array(got) - sim.u)) / max(1.0, np.max(np.abs(sim.u)))
    assert 0 < err <= SINGLE_U_TOLERANCE
    loop = simulate_fmu(str(out / f"{P4}_closed_loop.fmu"), stop_time=2.0, step_size=1e-3, output_interval=1e-3,
                        output=[*states, "u1", "u2"])  # fmt: skip
    X = np.column_stack([loop[n] for n in states])
    np.testing.assert_allclose(X[:-1], sim.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(X[-1], sim.x_final, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.column_stack([loop["u1"], loop["u2"]])[:-1], sim.u, rtol=1e-12, atol=1e-12)
