"""Every number through one gate (smcgen.runtime.gate): overrides = a spec written with those values.

An override is checked by the spec's own rules (same message), re-runs the design checks
with the new numbers (A11 - A12 F Hurwitz, Q and P positive definite) and re-solves P from
(3) with the solver of the spec path, so a run with an override and a run of a spec written
with that value give the same bits.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import PAPER_SPEC, needs_cc, shared_artifacts, smcgen_cli
from smcgen.build.pipeline import generate
from smcgen.core._toml import read_toml
from smcgen.core.errors import SpecError, VerificationError
from smcgen.derivation.design import derive
from smcgen.engines.simulator import simulate
from smcgen.model.spec import load_spec, parse_spec
from smcgen.runtime.gate import apply_overrides, parse_set
from smcgen.runtime.loader import load_artifacts

pytestmark = needs_cc

ROOT = Path(__file__).resolve().parent.parent
COUPLED4 = ROOT / "tests" / "specs" / "coupled4.toml"


def _toml_value(v: object) -> str:
    return json.dumps(v)


def _artifacts_of(raw: dict, tmp: Path, name: str):
    path = tmp / f"{name}.toml"
    # a spec file written with the values (TOML through the JSON subset it shares for numbers and lists)
    path.write_text(_dump_toml(raw))
    folder = generate(path, tmp / name, quiet=True)
    return load_artifacts(folder)


def _dump_toml(raw: dict) -> str:
    """A minimal TOML writer for the spec layout (tables of scalars, lists and one level of sub-tables)."""
    lines: list[str] = []

    def table(prefix: str, t: dict) -> None:
        subs = {k: v for k, v in t.items() if isinstance(v, dict)}
        lines.append(f"[{prefix}]")
        for k, v in t.items():
            if not isinstance(v, dict):
                lines.append(f"{k} = {_toml_value(v)}")
        for k, v in subs.items():
            table(f"{prefix}.{k}", v)

    lines.append(f"name = {_toml_value(raw['name'])}")
    for top in ("plant", "controller"):
        table(top, raw[top])
    for sname, scen in raw["scenario"].items():
        table(f"scenario.{sname}", scen)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize(
    ("spec", "overrides"),
    [
        (PAPER_SPEC, {"F": [[2, 1]]}),
        (PAPER_SPEC, {"mu": 100, "Q": [[2, 0], [0, 1]]}),
        (PAPER_SPEC, {"plant.c": 0.25, "gamma": [0.3]}),
        (PAPER_SPEC, {"scenario.dt": 0.0005, "scenario.x0": [0.3, -0.1, 0.2]}),
        (COUPLED4, {"F": [[3, 0.5], [-2.5, 2]], "plant.k1": 0.3}),
    ],
    ids=["F", "mu-Q", "plant.c-gamma", "dt-x0", "coupled4-F-k1"],
)
def test_an_override_is_the_spec_written_with_it(tmp_path, tmp_path_factory, spec, overrides) -> None:
    """Same p (P re-solved from (3)), same trajectory, bit for bit, in both engines."""
    raw = read_toml(spec)
    base = shared_artifacts(tmp_path_factory, spec)  # the spec's own artifacts, generated once per session
    scen = base.manifest.default_scenario
    written = _artifacts_of(apply_overrides(raw, overrides, scen), tmp_path, "written")
    for engine in ("loop", "fused"):
        a = simulate(base, overrides=overrides, engine=engine)
        b = simulate(written, engine=engine)
        assert np.array_equal(a.x, b.x) and np.array_equal(a.x_final, b.x_final), engine
        assert np.array_equal(a.u, b.u) and np.array_equal(a.sigma, b.sigma), engine
    ra, rb = base.resolve(overrides=overrides), written.resolve()
    assert np.array_equal(ra.p, rb.p) and np.array_equal(ra.P, rb.P)
    assert a.summary()["overrides"] == overrides and b.summary()["overrides"] == {}


@pytest.mark.parametrize("spec", [PAPER_SPEC, COUPLED4])
def test_the_spec_path_and_the_gate_solve_3_alike(paper_artifacts, spec, tmp_path_factory) -> None:
    """derive() (control.lyap, method scipy) and the gate (SciPy) give the same P, bit for bit."""
    art = paper_artifacts if spec == PAPER_SPEC else shared_artifacts(tmp_path_factory, spec)
    P_spec = derive(load_spec(spec)).lyap.P
    assert np.array_equal(art.resolve().P, P_spec)


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("mu", -5),
        ("epsilon", 0),
        ("gamma", [-1]),
        ("switch_fraction", 2),
        ("switching", "square"),
        ("F", [[1, 2, 3]]),
        ("plant.c", float("nan")),
        ("scenario.dt", 0.0007),
        ("scenario.x0", [0.1, 0.2]),
    ],
)
def test_a_bad_value_gets_the_spec_message(paper_artifacts, key, value) -> None:
    """The gate's message is exactly the one parse_spec gives a spec with that value."""
    raw = read_toml(PAPER_SPEC)
    with pytest.raises(SpecError) as spec_err:
        parse_spec(apply_overrides(raw, {key: value}, "nominal"))
    with pytest.raises(SpecError) as gate_err:
        simulate(paper_artifacts, overrides={key: value})
    assert str(gate_err.value) == str(spec_err.value)


@pytest.mark.parametrize(
    ("key", "needle"),
    [
        ("exponent", "exponent: structural"),
        ("law", "law: structural (choose the law with --law)"),
        ("P", "P: derived from (3)"),
        ("scenario.disturbance", "scenario.disturbance: not a scenario key that can be set"),
        ("super_twisting.k3", "controller.super_twisting: unknown key 'k3'"),
        ("reference.exponent", "reference.exponent: structural"),
        ("zeta", "zeta: not a key of this spec"),
        ("plant.zz", "the plant has no parameter 'zz'"),
    ],
)
def test_unknown_and_structural_keys_are_refused(paper_artifacts, key, needle) -> None:
    with pytest.raises(SpecError, match=needle.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        simulate(paper_artifacts, overrides={key: [[1.0]] if key == "P" else 1})


def test_a_failed_design_check_is_refused_unless_forced(paper_artifacts) -> None:
    """F = [[1, -3]]: A11 - A12 F has eigenvalues 0.38 and 2.62, not Hurwitz (exit 1 in the CLI)."""
    with pytest.raises(VerificationError, match="closed_loop_hurwitz"):
        simulate(paper_artifacts, overrides={"F": [[1, -3]]})
    res = simulate(paper_artifacts, overrides={"F": [[1, -3]]}, force=True, state_bound=1e6)
    assert res.summary()["forced"] == ["closed_loop_hurwitz", "p_solves_3"]
    with pytest.raises(VerificationError, match="q_positive_definite"):
        simulate(paper_artifacts, overrides={"Q": [[1, 0], [0, -1]]})


def test_a_bare_plant_parameter_name_and_plant_prefix(paper_artifacts) -> None:
    a = paper_artifacts.resolve(overrides={"c": 0.2})
    b = paper_artifacts.resolve(overrides={"plant.c": 0.2})
    assert np.array_equal(a.p, b.p) and a.values["plant.c"] == 0.2


def test_the_given_P_ties_F(tmp_path) -> None:
    """A spec that gives P: P may be overridden (checked against (3)), F may not."""
    spec = ROOT / "tests" / "specs" / "dcmotor.toml"
    art = load_artifacts(generate(spec, tmp_path / "dc", quiet=True))
    assert "P" in read_toml(spec)["controller"]
    with pytest.raises(SpecError, match="F: the spec gives P"):
        art.resolve(overrides={"F": [[3.0]]})


def test_parse_set() -> None:
    assert parse_set(["mu=100", "F=[[2, 1]]", "switching=tanh", "scenario.noise.seed=3", "x0_spread = 1e-3"]) == {
        "mu": 100,
        "F": [[2, 1]],
        "switching": "tanh",
        "scenario.noise.seed": 3,
        "x0_spread": 1e-3,
    }
    with pytest.raises(SpecError, match="expected KEY=VALUE"):
        parse_set(["mu"])
    with pytest.raises(SpecError, match="expected a TOML value"):
        parse_set(["F=[[2, 1]"])


def test_barrier_has_no_functions_of_its_own(paper_artifacts) -> None:
    with pytest.raises(SpecError, match="initial_controller_state"):
        paper_artifacts.controller("barrier")
    assert paper_artifacts.initial_controller_state("barrier").tolist() == [0.0, 0.2, 1.0]
    assert paper_artifacts.initial_controller_state("adaptive").tolist() == [0.0, 0.2, 0.0]
    assert paper_artifacts.initial_controller_state("reference").tolist() == [0.2]
    assert paper_artifacts.initial_controller_state("adaptive", {"va0": 0.5}).tolist() == [0.0, 0.5, 0.0]


def _cli(*args: object, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``smcgen ARGS`` in this process (the exit status, stdout and stderr a process would give)."""
    return smcgen_cli(*args, cwd=cwd)


def test_cli_set(tmp_path, paper_artifacts) -> None:
    art = paper_artifacts.folder
    ok = _cli(
        "simulate", PAPER_SPEC, "--artifacts", art, "--set", "mu=100", "--set", "F=[[2, 1]]", "-o", "ok", cwd=tmp_path
    )
    assert ok.returncode == 0, ok.stderr
    summary = json.loads((tmp_path / "ok" / "summary.json").read_text())
    assert summary["overrides"] == {"mu": 100, "F": [[2, 1]]} and summary["forced"] == []
    ref = simulate(paper_artifacts, overrides={"mu": 100, "F": [[2, 1]]})
    assert summary["iae"] == ref.summary()["iae"]
    bad = _cli("simulate", PAPER_SPEC, "--artifacts", art, "--set", "mu=-5", "-o", "bad", cwd=tmp_path)
    assert (
        bad.returncode == 2
        and bad.stderr.strip() == "smcgen: error: controller.mu: expected a positive number, found -5"
    )
    assert not (tmp_path / "bad").exists()
    unstable = _cli("simulate", PAPER_SPEC, "--artifacts", art, "--set", "F=[[1, -3]]", "-o", "u", cwd=tmp_path)
    assert unstable.returncode == 1 and "closed_loop_hurwitz" in unstable.stderr and not (tmp_path / "u").exists()
    forced = _cli(
        "simulate", PAPER_SPEC, "--artifacts", art, "--set", "F=[[1, -3]]", "--force", "--state-bound", "1e6",
        "-o", "f", cwd=tmp_path,
    )  # fmt: skip
    assert forced.returncode in (0, 3), forced.stderr
    assert json.loads((tmp_path / "f" / "summary.json").read_text())["forced"] == ["closed_loop_hurwitz", "p_solves_3"]
    structural = _cli("simulate", PAPER_SPEC, "--artifacts", art, "--set", "exponent=[7, 5]", cwd=tmp_path)
    assert structural.returncode == 2 and "edit the spec" in structural.stderr and "Traceback" not in structural.stderr


def test_each_manifest_runs_its_own_P_whatever_was_resolved_before(paper_design) -> None:
    """The gate's memo of (3) keyed the design's P too: two manifests with the same A11, A12, F and Q but another
    P (a forced or edited one, here the paper's P times 1.01) each run their own, in either order (the memo
    once handed the first one's P to the second: tests passed or failed by the order they ran in)."""
    from conftest import with_P_scaled
    from smcgen.verify.artifacts import memory_artifacts

    d = paper_design
    bad = with_P_scaled(d, 1.01)
    for first, second in ((bad, d), (d, bad)):
        for design in (first, second):
            P = np.asarray(memory_artifacts(design).resolve(None, None, {}, force=True).values["P"], float)
            assert np.array_equal(P, np.asarray(design.lyap.P, float))
