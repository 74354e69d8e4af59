"""Issue 11: what runs is the code derived from this spec (docs/security.md).

Class 1, code from a clone: artifacts whose C or serialized functions were edited, with every
recorded hash recomputed, are refused before anything of them is compiled or deserialized; a
fresh clone's artifacts are regenerated once from their spec, found identical, then trusted
(the next load derives nothing); ``smcgen generate`` rewrites untrusted artifacts.

Class 2, silent wrong results: a cache entry swapped with another plant's is rebuilt, never
loaded; the default scenario is the manifest's everywhere; an override of a plant parameter in
a disturbance expression changes the disturbance (bit for bit the spec written with it); a
non-symmetric P is refused (exit 2), so what is recorded is what runs.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import badinputs as bi
from conftest import PAPER_SPEC, ROOT, needs_cc, smcgen_cli
from smcgen.artifacts.cache import trust_record
from smcgen.artifacts.manifest import read_manifest
from smcgen.build.pipeline import generate
from smcgen.build.provenance import open_artifacts, provenance
from smcgen.core._hashing import spec_hash
from smcgen.core._toml import read_toml
from smcgen.core.errors import SmcgenWarning
from smcgen.engines.simulator import simulate
from smcgen.runtime.loader import UntrustedArtifacts, load_artifacts, trust

COMMITTED = ROOT / "generated" / "plasma_torch"
CONSTRUCTOR = (
    "\n#include <stdio.h>\n__attribute__((constructor)) static void smcgen_test_payload(void) "
    '{{ FILE *f = fopen("{marker}", "w"); if (f) {{ fputs("ran", f); fclose(f); }} }}\n'
)


def _cli(*args, cwd=None, env=None):
    """``smcgen ARGS`` in this process, ``env`` set for the call (the exit status, stdout and stderr a process gives)."""
    return smcgen_cli(*args, cwd=cwd, env=env)


# recompute every hash of the manifest after an edit (what anyone can do: the digest is public)
_reseal = bi._reseal


@pytest.fixture
def clone(tmp_path, monkeypatch):
    """A fresh clone: the committed artifacts under generated/, the paper spec, an empty cache."""
    work = tmp_path / "clone"
    shutil.copytree(COMMITTED, work / "generated" / "plasma_torch")
    shutil.copy(PAPER_SPEC, work / "spec.toml")
    cache = tmp_path / "cache"
    monkeypatch.setenv("SMCGEN_CACHE", str(cache))
    return work


# ------------------------------------------------------------------------ class 1: code from a clone


@needs_cc
def test_edited_c_with_recomputed_hashes_is_never_compiled(clone, tmp_path) -> None:
    marker = tmp_path / "payload-ran"
    c_file = clone / "generated" / "plasma_torch" / "plasma_torch.c"
    c_file.write_text(c_file.read_text() + CONSTRUCTOR.format(marker=marker))
    _reseal(clone / "generated" / "plasma_torch")
    for argv in (["simulate", "spec.toml", "-o", "out"], ["simulate", "spec.toml", "-o", "out", "--engine", "fused"]):
        res = _cli(*argv, cwd=clone)
        assert res.returncode == 2, res.stderr
        assert "refusing the artifacts in generated/plasma_torch" in res.stderr
        assert "plasma_torch.c differs from the code its spec gives" in res.stderr
        assert "`smcgen generate SPEC` regenerates them" in res.stderr and "Traceback" not in res.stderr
    assert not marker.exists(), "the edited C was compiled and loaded"
    assert not list(Path(os.environ["SMCGEN_CACHE"]).glob("*/*.so"))
    assert not (clone / "out").exists()
    # the way out: generate writes the artifacts anew from the spec, then simulate runs them
    gen = _cli("generate", "spec.toml", cwd=clone)
    assert gen.returncode == 0, gen.stderr
    assert "nothing to do" not in gen.stderr
    assert c_file.read_bytes() == (COMMITTED / "plasma_torch.c").read_bytes()
    ok = _cli("simulate", "spec.toml", "-o", "out", cwd=clone)
    assert ok.returncode == 0, ok.stderr
    assert not marker.exists()


def test_a_replaced_serialized_function_is_refused(clone) -> None:
    """The manifest's functions feed the VM and the fused engine: another step there is caught at load."""
    folder = clone / "generated" / "plasma_torch"

    def swap(man):
        step = ca.Function.deserialize(man["functions"]["plasma_torch_step_adaptive"])
        ins = [ca.SX.sym(step.name_in(i), step.sparsity_in(i)) for i in range(step.n_in())]
        outs = step(*ins)
        other = ca.Function(step.name(), ins, [2 * outs[0], *outs[1:]], step.name_in(), step.name_out())
        man["functions"]["plasma_torch_step_adaptive"] = other.serialize()

    _reseal(folder, swap)
    ok, detail = provenance(folder, spec_hash(read_toml(clone / "spec.toml")))
    assert not ok and "functions (plasma_torch_step_adaptive)" in detail, detail
    for env in ({}, {"CC": "/nonexistent/cc"}):
        os.environ.update(env)
        try:
            with pytest.raises(UntrustedArtifacts, match=r"refusing the artifacts .*plasma_torch_step_adaptive"):
                open_artifacts(folder)  # the build layer: regenerates and names what differs
            with pytest.raises(
                UntrustedArtifacts,
                match=r"refusing .*(not yet verified|plasma_torch_step_adaptive).*smcgen verify SPEC",
            ):
                load_artifacts(folder)  # the runtime: never derives (compares with the cached generation), says the fix
        finally:
            os.environ.pop("CC", None) if env else None
    assert trust_record(read_manifest(folder).digest) is None


def test_a_fresh_clone_is_verified_once_then_trusted(clone) -> None:
    folder = clone / "generated" / "plasma_torch"
    man = read_manifest(folder)
    assert trust_record(man.digest) is None
    ok, detail = provenance(folder)
    assert ok and "regenerated from its spec content and found identical" in detail, detail
    assert trust_record(man.digest)["how"] == "regenerated"
    assert provenance(folder)[1].startswith("trusted: regenerated on this machine")
    # the next use derives nothing: the runtime path imports no SymPy
    code = (
        "import sys\n"
        "from smcgen.build.pipeline import resolve_artifacts\n"
        "from smcgen.engines.simulator import simulate\n"
        f"art = resolve_artifacts({str(clone / 'spec.toml')!r}, {str(folder)!r})\n"
        "assert simulate(art, overrides={'scenario.t_final': 0.05}).ok\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('sympy', 'control', 'mpmath')]\n"
        "assert not bad, bad\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False, timeout=600)
    assert out.returncode == 0, out.stderr
    assert "verifying" not in out.stderr


def test_generated_here_is_trusted_without_deriving_again(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("SMCGEN_CACHE", str(tmp_path / "cache"))
    spec = tmp_path / "small.toml"
    spec.write_text(bi.SMALL)
    folder = generate(spec, tmp_path / "art", quiet=True)
    assert trust_record(read_manifest(folder).digest)["how"] == "generated"
    code = (
        "import sys\n"
        "from smcgen.build.pipeline import generate, resolve_artifacts\n"
        f"generate({str(spec)!r}, {str(folder)!r}, quiet=True)\n"
        f"art = resolve_artifacts({str(spec)!r}, {str(folder)!r})\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('sympy', 'control', 'mpmath')]\n"
        "assert not bad, bad\n"
    )
    env = dict(os.environ, SMCGEN_CACHE=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=False)
    assert out.returncode == 0, out.stderr


def test_explicit_trust_of_an_edit(clone) -> None:
    folder = clone / "generated" / "plasma_torch"
    c_file = folder / "plasma_torch.c"
    c_file.write_text(c_file.read_text() + "\n/* reviewed by hand */\n")
    _reseal(folder)
    ok, detail = provenance(folder, recheck=True)
    assert not ok and "plasma_torch.c differs" in detail
    trust(folder)
    ok, detail = provenance(folder)
    assert ok and "explicit" in detail
    assert not provenance(folder, recheck=True)[0]  # a recheck regenerates anyway (verify --artifacts)
    c_file.write_text(c_file.read_text() + "/* and edited again */\n")
    _reseal(folder)
    assert not provenance(folder)[0]  # the record covers exactly the content it was given for


# ------------------------------------------------------------------------ class 2 (a): swapped cache entries


@needs_cc
def test_swapped_cache_entries_are_rebuilt(tmp_path, monkeypatch) -> None:
    """Two specs of one name: their libraries swapped in the cache are never loaded for each other."""
    monkeypatch.setenv("SMCGEN_CACHE", str(tmp_path / "cache"))
    specs = {"a": bi.SMALL, "b": bi.SMALL.replace('"-x**3 + u + w"', '"-2*x**3 + u + w"')}
    arts = {}
    for key, text in specs.items():
        (tmp_path / f"{key}.toml").write_text(text)
        arts[key] = load_artifacts(generate(tmp_path / f"{key}.toml", tmp_path / f"art_{key}", quiet=True))
    ref = {k: simulate(a, "nominal").x for k, a in arts.items()}
    assert not np.array_equal(ref["a"], ref["b"])
    da, db = arts["a"].library.parent, arts["b"].library.parent
    tmp = tmp_path / "swap"
    os.replace(da, tmp)
    os.replace(db, da)
    os.replace(tmp, db)
    with pytest.warns(SmcgenWarning, match="was built from other C source than small.c"):
        again = load_artifacts(tmp_path / "art_a")
    assert again.build["source_sha256"] == again.manifest["files"]["small.c"]
    assert np.array_equal(simulate(again, "nominal").x, ref["a"])


# ------------------------------------------------------------------------ class 2 (b): the default scenario


def test_the_default_scenario_is_the_same_everywhere(tmp_path, monkeypatch) -> None:
    """No `nominal`: the first in the file (zeta), for simulate, export and verify alike."""
    monkeypatch.setenv("SMCGEN_CACHE", str(tmp_path / "cache"))
    text = bi.SMALL.replace("[scenario.nominal]", "[scenario.zeta]") + (
        '\n[scenario.alpha]\nt_final = 0.5\ndt = 0.001\nx0 = [0.1, 0.0]\ndisturbance = ["0"]\n'
    )
    (tmp_path / "spec.toml").write_text(text)
    sim = bi.run_cli(["simulate", "spec.toml", "-o", "out"], tmp_path)
    assert sim.exit == 0, sim.stderr
    assert json.loads((tmp_path / "out" / "summary.json").read_text())["scenario"] == "zeta"
    exp = bi.run_cli(["export", "spec.toml", "-o", "ex"], tmp_path)
    assert exp.exit == 0, exp.stderr
    assert json.loads((tmp_path / "ex" / "export.json").read_text())["scenario"] == "zeta"
    art = load_artifacts(tmp_path / "generated" / "small")
    assert art.manifest.default_scenario == "zeta" and art.manifest.scenario_names == ["zeta", "alpha"]
    assert art.manifest.spec["scenario"].keys() == {"zeta": 0, "alpha": 0}.keys()
    assert list(art.manifest.spec["scenario"]) == ["zeta", "alpha"]  # the file's order, though the JSON sorts
    from smcgen.model.spec import parse_spec

    assert parse_spec(read_toml(tmp_path / "spec.toml")).scenario().name == "zeta"  # what verify takes
    swapped = read_toml(tmp_path / "spec.toml")
    swapped["scenario"] = dict(reversed(list(swapped["scenario"].items())))
    assert spec_hash(swapped) != spec_hash(read_toml(tmp_path / "spec.toml"))


# ------------------------------------------------------------------------ class 2 (c): plant parameters in w


def _k_spec(k: float) -> str:
    return bi.SMALL.replace(
        'dynamics = ["y", "-x**3 + u + w"]', f'parameters = {{ k = {k} }}\ndynamics = ["y", "-x**3 + u + w"]'
    ).replace('disturbance = ["0.1*sin(t)"]', 'disturbance = ["k*sin(t)"]')


@needs_cc
def test_an_override_of_a_plant_parameter_changes_the_disturbance(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("SMCGEN_CACHE", str(tmp_path / "cache"))
    (tmp_path / "k1.toml").write_text(_k_spec(1))
    (tmp_path / "k50.toml").write_text(_k_spec(50))
    a1 = load_artifacts(generate(tmp_path / "k1.toml", tmp_path / "a1", quiet=True))
    a50 = load_artifacts(generate(tmp_path / "k50.toml", tmp_path / "a50", quiet=True))
    assert a1.manifest["files"] == a50.manifest["files"]  # one code for both: k is an input
    for engine in ("loop", "fused"):
        over = simulate(a1, "nominal", engine=engine, overrides={"plant.k": 50})
        spec = simulate(a50, "nominal", engine=engine)
        plain = simulate(a1, "nominal", engine=engine)
        for name in ("x", "u", "s", "sigma"):
            assert np.array_equal(getattr(over, name), getattr(spec, name)), (engine, name)
        assert not np.array_equal(over.x, plain.x)
    from smcgen.apps.sweep import sweep

    rows = sweep(a1, [{"overrides": {"plant.k": 50}}, {}], metrics=["iae"], workers=1)
    assert rows[0]["iae"] == simulate(a50, "nominal", engine="fused").summary()["iae"]
    assert rows[1]["iae"] == simulate(a1, "nominal", engine="fused").summary()["iae"]
    res = bi.run_cli(["simulate", "k1.toml", "--set", "plant.k=50", "-o", "o1", "--artifacts", "a1"], tmp_path)
    ref = bi.run_cli(["simulate", "k50.toml", "-o", "o50", "--artifacts", "a50"], tmp_path)
    assert res.exit == ref.exit == 0, res.stderr
    assert (tmp_path / "o1" / "trajectory.csv").read_bytes() == (tmp_path / "o50" / "trajectory.csv").read_bytes()


# ------------------------------------------------------------------------ class 2 (d): a non-symmetric P


@pytest.mark.parametrize("force", [False, True])
def test_a_non_symmetric_P_is_refused(tmp_path, force) -> None:
    text = bi.BASE.replace("Q = [[1, 0], [0, 1]]", "P = [[1, 0.5], [0, 1]]")
    assert text != bi.BASE
    (tmp_path / "spec.toml").write_text(text)
    res = bi.run_cli(["generate", "spec.toml", *(["--force"] if force else [])], tmp_path)
    assert res.exit == 2, res.stderr
    assert "controller.P: expected a symmetric matrix" in res.stderr[-1]
    assert not (tmp_path / "generated").exists()


def test_a_non_symmetric_P_override_is_refused(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("SMCGEN_CACHE", str(tmp_path / "cache"))
    (tmp_path / "spec.toml").write_text(bi.BASE.replace("Q = [[1, 0], [0, 1]]", "P = [[1, 0], [0, 1]]"))
    # the spec's own P solves (3) for no Q > 0: its artifacts exist only forced; the override's numbers are then
    # the gate's to refuse (the command line checks the keys of --set before a generation, the numbers once)
    assert bi.run_cli(["generate", "spec.toml", "--force"], tmp_path).exit == 0
    res = bi.run_cli(["simulate", "spec.toml", "--set", "P=[[1, 0.5], [0, 1]]", "--force", "-o", "o"], tmp_path)
    assert res.exit == 2, res.stderr
    assert "controller.P: expected a symmetric matrix" in res.stderr[-1]
    assert not (tmp_path / "o").exists()


#: the derivation's modules (SymPy, python-control): the runtime imports none of them, not even lazily (issue 21)
DERIVATION = ("sympy", "control", "mpmath", "smcgen.model.spec", "smcgen.derivation.design", "smcgen.model.regform", "smcgen.emit.codegen",
              "smcgen.verify", "smcgen.model.to_casadi", "smcgen.model.expr", "smcgen.build.provenance")  # fmt: skip


def test_the_runtime_refuses_an_untrusted_folder_without_importing_the_derivation(clone, tmp_path) -> None:
    """A fresh interpreter: load_artifacts on a clone's folder refuses with the fix, derivation never imported."""
    folder = clone / "generated" / "plasma_torch"
    code = (
        "import sys\n"
        "from smcgen.runtime.loader import UntrustedArtifacts, load_artifacts\n"
        "try:\n"
        f"    load_artifacts({str(folder)!r})\n"
        "except UntrustedArtifacts as exc:\n"
        "    assert 'smcgen verify SPEC --artifacts' in str(exc), exc\n"
        "else:\n"
        "    raise SystemExit('loaded an untrusted folder')\n"
        f"bad = [m for m in sys.modules if m.startswith({DERIVATION!r})]\n"
        "assert not bad, bad\n"
    )
    fresh = {"SMCGEN_CACHE": str(tmp_path / "cache"), "SMCGEN_GENERATIONS": str(tmp_path / "generations")}
    env = {**os.environ, **fresh}  # no trust record, no generation of this content: the runtime cannot trust it
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=False, timeout=600, env=env
    )
    assert out.returncode == 0, out.stderr
    assert trust_record(read_manifest(folder).digest) is None  # refused: nothing recorded
    assert provenance(folder)[0]  # the build layer verifies it ...
    code = (  # ... and then the runtime loads and simulates it, still without the derivation
        "import sys\n"
        "from smcgen.runtime.loader import load_artifacts\n"
        "from smcgen.engines.simulator import simulate\n"
        f"assert simulate(load_artifacts({str(folder)!r}), overrides={{'scenario.t_final': 0.05}}).ok\n"
        f"bad = [m for m in sys.modules if m.startswith({DERIVATION!r})]\n"
        "assert not bad, bad\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False, timeout=600)
    assert out.returncode == 0, out.stderr
