"""Every invalid spec is refused before anything is written (CONTRACT.md section 1).

The cases live in ``tests/badinputs.py`` (which also writes docs/bad_inputs.md).
Each runs in process through ``generate``, ``verify`` and ``simulate`` (default output
folders, an empty working folder); a fifth of them, and the risky ones, also as
``python -m smcgen`` subprocesses (one command each, rotating, in parallel). Asserted:
exit 2, exactly one line ``smcgen: error: ...`` naming the key, no traceback, the same
message from every command, nothing left in the folder. Designs that fail an
assumption exit 1 and write nothing unless ``--force``. The document must be current.
"""

from __future__ import annotations

import concurrent.futures as cf
import functools
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import sympy as sp

import badinputs as bi
from conftest import ROOT, needs_cc, run_split
from smcgen.core.errors import SpecError
from smcgen.engines.simulator import simulate
from smcgen.model.expr import MAX_DEPTH, MAX_LENGTH, parse_expr
from smcgen.model.spec import parse_spec

SPEC_IDS = [c.id for c in bi.SPEC_CASES]
DESIGN_BROKEN = {  # a design-assumption failure that crashes instead of exiting 1: not in my files
}


# The catalogue's outcomes are computed once per session (tests/conftest.py run_split): the
# per-case tests and the doc-current test of both xdist workers read the same results, the spec
# cases in slices the workers share out (each case runs in its own fresh folder, so a slice's
# outcomes do not depend on which process ran it; the doc test compares all of them).
SPEC_SLICES = 8


def _slices(cases, n):
    size = -(-len(cases) // n)
    return [cases[i : i + size] for i in range(0, len(cases), size)]


@pytest.fixture(scope="session")
def spec_results(tmp_path_factory):
    parts = [functools.partial(bi.spec_outcomes, cases=s) for s in _slices(bi.SPEC_CASES, SPEC_SLICES)]
    results: dict = {}
    for part in run_split(tmp_path_factory, "bad_specs", parts):
        results.update(part)  # in catalogue order: the document numbers the rows
    return results


@pytest.fixture(scope="session")
def design_results(tmp_path_factory):
    # one part per design (each derives, verifies and generates its own spec in fresh folders): the workers
    # share them out instead of one deriving all eleven while the other waits
    parts = [functools.partial(bi.design_outcomes, cases=[c]) for c in bi.DESIGN_CASES]
    results: dict = {}
    for part in run_split(tmp_path_factory, "bad_designs", parts):
        results.update(part)  # in catalogue order
    return results


#: the faults in slices the workers share out, each slice on a template folder of its own
FAULT_SLICES = 2


@pytest.fixture(scope="session")
def fault_results(tmp_path_factory):
    parts = [functools.partial(bi.fault_outcomes, faults=s) for s in _slices(bi.FAULTS, FAULT_SLICES)]
    results: dict = {}
    for part in run_split(tmp_path_factory, "faults", parts):
        results.update(part)  # in catalogue order
    return results


def _subprocess(case: bi.Case, command: list[str], folder: Path) -> bi.Outcome:
    spec = bi.prepare(case, folder)
    before = {p for p in folder.rglob("*")}
    env = dict(os.environ, PYTHONWARNINGS="default")
    res = subprocess.run(
        [sys.executable, "-m", "smcgen", *command, spec, *case.args],
        capture_output=True,
        text=True,
        cwd=folder,
        env=env,
        check=False,
        timeout=300,
    )
    written = sorted(str(p.relative_to(folder)) for p in folder.rglob("*") if p not in before and p.is_file())
    lines = [ln for ln in bi._portable(res.stderr).splitlines() if ln.strip()]
    return bi.Outcome(res.returncode, lines, res.stdout, written)


#: the cases also run as real ``python -m smcgen`` processes (about 1 s each, the imports): a handful
#: spread over the catalogue (every 25th case, the commands rotating), and those where a fresh
#: interpreter could differ from main() in process (warnings on stderr, the parser's recursion limits,
#: file reading, the payload); every case runs in process through main(argv) (issue 28)
SUBPROCESS = set(SPEC_IDS[::25]) | {
    "not-utf8",
    "toml-deep-arrays",
    "toml-date",
    "huge-file",
    "dynamics-payload",
    "dynamics-deep",
    "dynamics-too-long",
    "too-many-steps",
    "param-huge-int",
    "A21-undefined",
    "disturbance-payload",
    # issue 11: a fresh interpreter must refuse them as promptly (they crashed or hung before)
    "name-newline",
    "steps-overflow",
    "power-of-product",
    "expansion-too-large",
    "exponent-huge",
    "set-reference",
}
#: one refused design as a real process (a whole derivation in a fresh interpreter: exit 1, nothing written)
SUBPROCESS_DESIGN = {"not-hurwitz"}


#: the real processes in halves the workers share out
SUBPROCESS_SLICES = 2


@pytest.fixture(scope="session")
def subprocess_results(tmp_path_factory):
    parts = [functools.partial(_subprocess_outcomes, part=i) for i in range(SUBPROCESS_SLICES)]
    results: dict = {}
    for part in run_split(tmp_path_factory, "bad_subprocess", parts):
        results.update(part)
    return results


def _subprocess_jobs() -> list[tuple[str, bi.Case, list[str], str]]:
    """``(id, case, [command], folder name)`` of each real process: the commands rotating over SUBPROCESS."""
    jobs = []
    for i, case in enumerate(c for c in bi.SPEC_CASES if c.id in SUBPROCESS):
        command = case.commands[i % len(case.commands)]
        jobs.append((case.id, case, [command], f"{case.id}-{command}"))
    for case in bi.DESIGN_CASES:
        if case.id in SUBPROCESS_DESIGN:
            jobs.append((case.id, case, ["generate"], f"design-{case.id}"))
    return jobs


def _subprocess_outcomes(root: Path, part: int = 0) -> dict[str, tuple[str, bi.Outcome]]:
    """The ``part``-th of SUBPROCESS_SLICES interleaved slices of the cases of SUBPROCESS as real
    ``python -m smcgen`` processes, several at a time."""
    jobs = {
        cid: (case, command, root / name) for cid, case, command, name in _subprocess_jobs()[part::SUBPROCESS_SLICES]
    }
    for _, _, folder in jobs.values():
        folder.mkdir()
    with cf.ThreadPoolExecutor(max_workers=max(2, os.cpu_count() or 2) + 1) as pool:
        futures = {cid: pool.submit(_subprocess, *job) for cid, job in jobs.items()}
        return {cid: (jobs[cid][1][0], fut.result()) for cid, fut in futures.items()}


def _assert_refused(out: bi.Outcome, case: bi.Case, what: str) -> None:
    assert out.exit == 2, f"{what}: exit {out.exit}, stderr {out.stderr}"
    assert len(out.stderr) == 1, f"{what}: expected one line, got {out.stderr}"
    assert out.stderr[0].startswith("smcgen: error: "), f"{what}: {out.stderr}"
    assert case.key in out.stderr[0], f"{what}: {case.key!r} not in {out.stderr[0]!r}"
    assert "Traceback" not in out.stderr[0] and "internal error" not in out.stderr[0]
    assert out.written == [], f"{what}: wrote {out.written}"


@pytest.mark.parametrize("case", bi.SPEC_CASES, ids=SPEC_IDS)
def test_invalid_spec_is_refused(case: bi.Case, spec_results, subprocess_results) -> None:
    outs = spec_results[case.id]
    for command, out in outs.items():
        _assert_refused(out, case, command)
    assert len({tuple(o.stderr) for o in outs.values()}) == 1, "the commands disagree"
    if case.id in subprocess_results:
        command, sub = subprocess_results[case.id]
        _assert_refused(sub, case, f"python -m smcgen {command}")
        assert sub.stderr == outs[command].stderr  # the document shows what the real CLI prints


def test_payload_ran_nothing(spec_results) -> None:
    """``__import__('os').system('touch pwned')`` as an equation: refused, and no file appears."""
    for out in spec_results["dynamics-payload"].values():
        assert "pwned" not in " ".join(out.written)
        assert "attribute access is not allowed" in out.message


@pytest.mark.parametrize("case", bi.DESIGN_CASES, ids=[c.id for c in bi.DESIGN_CASES])
def test_design_assumption_is_a_check_not_a_spec_error(
    case: bi.Case, design_results, subprocess_results, request
) -> None:
    if case.id in DESIGN_BROKEN:
        request.applymarker(pytest.mark.xfail(reason=DESIGN_BROKEN[case.id], strict=True))
    gen, ver, force = (design_results[case.id][k] for k in ("generate", "verify", "generate --force"))
    assert gen.exit == 1, gen.stderr
    assert gen.written == [] and "nothing written" in gen.message and case.key in gen.message
    assert ver.exit == 1 and any(ln.startswith("FAIL") and case.key in ln for ln in ver.stdout.splitlines())
    assert force.exit == 0, force.stderr
    assert [w for w in force.written if w.endswith("manifest.json")], force.written
    if case.id in subprocess_results:
        _, sub = subprocess_results[case.id]
        assert sub.exit == 1 and sub.written == [] and sub.stderr == gen.stderr


def test_forced_manifest_says_so(tmp_path) -> None:
    case = next(c for c in bi.DESIGN_CASES if c.id == "not-hurwitz")
    out = bi.run_cli(["generate", "--force", bi.prepare(case, tmp_path)], tmp_path)
    assert out.exit == 0
    man = json.loads((tmp_path / "generated" / "small" / "manifest.json").read_text())
    assert man["forced"] is True
    assert any(not c["passed"] and c["name"] == "closed_loop_hurwitz" for c in man["checks"])
    # and a passing design is not marked forced
    ok = bi.run_cli(["generate", "-o", "ok", bi.prepare(bi.Case("ok", "", "", base="SMALL"), tmp_path)], tmp_path)
    assert ok.exit == 0 and json.loads((tmp_path / "ok" / "manifest.json").read_text())["forced"] is False


FAULT_EXPECT = {  # id: (exit, text in stderr, summary status prefix or None, backend)
    "so-truncated": (0, "does not match the hash recorded in build.json; rebuilding", "ok", "compiled"),
    "so-flipped": (0, "does not match the hash recorded in build.json; rebuilding", "ok", "compiled"),
    "build-record-edited": (0, "does not match the hash recorded in build.json; rebuilding", "ok", "compiled"),
    "c-flipped": (0, "plasma_torch.c is missing or does not match its recorded hash", "ok", "compiled"),
    "manifest-edited": (0, "manifest.json is unreadable or was altered", "ok", "compiled"),
    "manifest-deleted": (0, "regenerating plasma_torch (no artifacts", "ok", "compiled"),
    "no-compiler": (0, "falling back to CasADi's VM", "ok", "vm"),
    "broken-compiler": (4, "compiling plasma_torch.c with 'false' failed", None, None),
    "blow-up": (3, "the simulation failed: state z is beyond the state bound", "failed: state z", "compiled"),
    "state-bound": (3, "beyond the state bound 0.41 at sample", "failed: state z", "compiled"),
    "nan-disturbance": (3, "is not finite", "failed: state x is not finite", "compiled"),
    # issue 12 (CONTRACT.md 5.4): B(y) singular during the run: the run fails at that sample
    "singular-bx": (
        3,
        "the input gain B(y) is singular at sample 84",
        "failed: the input gain B(y) is singular",
        "compiled",
    ),
    # issue 11 (docs/security.md): edits with recomputed hashes are refused, never compiled or deserialized
    "c-edited-resealed": (2, "plasma_torch.c differs from the code its spec gives", None, None),
    "function-replaced": (
        2,
        "differs from the manifest its spec gives in functions (plasma_torch_step_adaptive)",
        None,
        None,
    ),
    # issue 11: environment and output problems are exit 4 with the path or command, input gaps exit 2
    "out-parent-file": (4, "-o afile/out: cannot create the folder: afile is a file", None, None),
    "cache-is-file": (4, "the cache folder ($SMCGEN_CACHE) cachefile is a file, not a folder", None, None),
    "memory-limit": (4, "more than the limit 1.05 MB ($SMCGEN_MAX_MEMORY)", None, None),
    "cc-with-flags": (0, "verifying generated/plasma_torch against its spec", "ok", "compiled"),
    "cc-timeout": (4, "compiling plasma_torch.c with 'hangcc' did not finish in 1 s", None, None),
    "sweep-seed": (2, "--seed: expected a non-negative integer, found -1", None, None),
    "sweep-spread": (2, "--x0-spread: expected a finite number >= 0, found inf", None, None),
    "sweep-run-type": (2, "run 0: disturbance_amplitude: expected a number or a list of numbers", None, None),
    "sweep-all-failed": (3, "no run of the sweep ended ok (1 failed, 0 refused)", None, None),
    "generate-other-plant": (2, "holds the artifacts of 'plasma_torch', not of 'other_plant'", None, None),
    # issue 27 (docs/security.md): links, sizes, ownership, in-tree caches, exit classes
    "link-in-folder": (
        0,
        "plasma_torch.h is a symbolic link (links in an artifact folder are never followed)",
        "ok",
        "compiled",
    ),
    "manifest-dev-zero": (2, "manifest.json is a symbolic link; smcgen never writes through one", None, None),
    "generated-is-link": (2, "generated/plasma_torch is a symbolic link; smcgen writes artifacts only", None, None),
    "foreign-manifest": (2, "holds the artifacts of 'another_tool', not of 'plasma_torch'", None, None),
    "cc-hangs-on-version": (4, "did not answer `--version` in 1 s", None, None),
    "cache-relative": (4, "$SMCGEN_CACHE: expected an absolute path", None, None),
    "cache-in-tree": (4, "is inside the git working tree", None, None),
    "max-memory-malformed": (4, "$SMCGEN_MAX_MEMORY: expected a number of bytes", None, None),
    "set-huge-int": (2, "--set mu: an integer of more than 4300 digits is not a number", None, None),
    "runs-dev-zero": (2, "/dev/zero is not a regular file", None, None),
    "deep-json-artifacts": (2, "--artifacts other holds files that are not artifacts of it", None, None),
    "manifest-wrong-shape": (0, "is sealed but not of the shape smcgen writes", "ok", "compiled"),
    "artifacts-uncreatable": (4, "cannot create the artifact folder afile/art", None, None),
    "plot-csv-field": (2, "not a runs.csv of smcgen sweep (field larger than field limit", None, None),
}


@needs_cc
@pytest.mark.parametrize("fault", bi.FAULTS, ids=[f.id for f in bi.FAULTS])
def test_fault_is_detected(fault, fault_results) -> None:
    code, needle, status, backend = FAULT_EXPECT[fault.id]
    out = fault_results[fault.id]
    assert out.exit == code, out.stderr
    assert needle in out.message
    assert "Traceback" not in out.message and "internal error" not in out.message
    if status is None:
        assert out.summary is None
    else:
        assert out.summary["status"].startswith(status) and out.summary["backend"] == backend


@needs_cc
def test_bad_inputs_doc_is_current(spec_results, design_results, fault_results) -> None:
    text = bi.render(spec_results, design_results, fault_results)
    current = bi.DOC.read_text() if bi.DOC.exists() else ""
    assert current == text, f"docs/bad_inputs.md is stale: run `{bi.REGENERATE}`"


def test_every_case_edits_its_base() -> None:
    ids = [c.id for c in (*bi.SPEC_CASES, *bi.DESIGN_CASES)]
    assert len(ids) == len(set(ids))
    for case in (*bi.SPEC_CASES, *bi.DESIGN_CASES):
        if case.raw is None and case.path == bi.SPEC_FILE:
            assert bi.spec_text(case) != bi.BASES[case.base].encode() or not case.edits
    # the bases themselves are valid (so each case tests its one change)
    for name, text in bi.BASES.items():
        parse_spec(tomllib.loads(text), source=name)


# ------------------------------------------------------------------ expressions: long flat sums


X = sp.Symbol("x", real=True)
Y = sp.Symbol("y", real=True)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("x" + " + x" * 499, 500 * X),
        ("x" + " - y + x" * 166, 167 * X - 166 * Y),
        ("x" + " * y" * 400, X * Y**400),
        ("2" + " * x / y" * 200, 2 * X**200 / Y**200),
        (" + ".join(f"{i}*x**{i % 7}*y" for i in range(1, 150)), sum(i * X ** (i % 7) * Y for i in range(1, 150))),
    ],
    ids=["sum-500", "sum-sub-333", "product-400", "product-div-400", "polynomial-149"],
)
def test_long_flat_chains_are_one_level(text: str, expected: sp.Expr) -> None:
    assert len(text) <= MAX_LENGTH
    assert sp.expand(parse_expr(text, {"x": X, "y": Y}, where="w") - expected) == 0


def test_a_flat_chain_counts_one_level_but_its_operands_nest() -> None:
    names = {"x": X}
    # a sum of MAX_DEPTH - 1 nested negations: depth MAX_DEPTH through the chain's operand
    assert parse_expr("x + " + "-" * (MAX_DEPTH - 2) + "x", names, where="w") is not None
    with pytest.raises(SpecError, match="nested too deeply"):
        parse_expr("x + " + "-" * (MAX_DEPTH - 1) + "x", names, where="w")
    # parenthesised nesting is still nesting, also inside a chain
    deep = "x * (" * MAX_DEPTH + "x" + ")" * MAX_DEPTH
    with pytest.raises(SpecError, match="nested too deeply"):
        parse_expr(deep, names, where="w")
    with pytest.raises(SpecError, match="nested too deeply"):
        parse_expr("x + " + deep, names, where="w")
    # errors inside a long chain still name the right place
    with pytest.raises(SpecError, match=r'column 2\d\d: "x/0"'):
        parse_expr("x" + " + x" * 50 + " + x/0" + " + x" * 50, names, where="w")


def test_a_plant_with_15_states_and_long_sums_is_accepted() -> None:
    n = 15
    states = [f"q{i}" for i in range(n)]
    long_sum = " + ".join(f"{(i % 5) - 2}*{states[i % (n - 1)]}*{states[(3 * i) % n]}" for i in range(120))
    dynamics = [states[i + 1] for i in range(n - 1)] + [
        " - ".join(f"{i + 1}*{s}" for i, s in enumerate(states)) + " + " + long_sum + " + u + w"
    ]
    assert len(dynamics[-1]) > 1000
    spec = parse_spec(
        {
            "name": "chain15",
            "plant": {"states": states, "inputs": ["u"], "disturbances": ["w"], "dynamics": dynamics},
            "controller": {
                "law": "adaptive",
                "F": [[1.0] * (n - 1)],
                "Q": np.eye(n - 1).tolist(),
                "gamma": [0.1],
                "omega": 0.1,
                "exponent": [5, 3],
                "mu": 10,
                "epsilon": 0.3,
                "Gamma": 0.3,
                "va0": 0.1,
            },
            "scenario": {"s": {"t_final": 1.0, "dt": 0.01, "x0": [0.1] * n, "disturbance": ["0"]}},
        }
    )
    assert spec.plant.n == n


# ------------------------------------------------------------------ docs/spec.md: the decision on c


def _escape_time(rhs: ca.Function, p: np.ndarray, forced: bool, horizon: float, chunk: float = 0.5):
    """First multiple of ``chunk`` at which the open loop (u = 0) leaves |x|_inf < 1e3, or None;
    RK4 with dt = 1 ms and the disturbance at the stage times: the simulator's own scheme."""
    x, t, off = ca.SX.sym("x", 3), ca.SX.sym("t"), ca.SX.sym("off")
    w = 0.2 * ca.sin(1.5 * ca.pi * (t + off)) if forced else 0
    F = ca.integrator(
        "F",
        "rk",
        {"x": x, "t": t, "p": off, "ode": rhs(x, 0, w, p)},
        0.0,
        chunk,
        {"number_of_finite_elements": round(chunk / 1e-3), "simplify": True},
    )
    xk, peak = np.array([0.4, 0.2, 0.2]), 0.0
    for k in range(round(horizon / chunk)):
        xk = np.asarray(F(x0=xk, p=k * chunk)["xf"], float).ravel()
        if not np.abs(xk).max() < 1e3:
            return (k + 1) * chunk, peak
        peak = max(peak, float(np.abs(xk).max()))
    return None, peak


def test_the_open_loop_facts_behind_c_in_docs_spec() -> None:
    """docs/spec.md: c = 0 stays bounded for 600 s; c = 0.1 escapes near 81 s unforced and near
    44 s with w, both after the 20 s horizon; c = -0.1, 0.2, -0.2 escape sooner unforced.
    Measured with the committed generated plant rhs (CasADi VM from the manifest)."""
    man = json.loads((ROOT / "generated" / "plasma_torch" / "manifest.json").read_text())
    rhs = ca.Function.deserialize(man["functions"]["plasma_torch_rhs"])
    table = {e["name"]: e for e in man["parameters"]}
    p = np.zeros(sum(e["size"] for e in man["parameters"]))
    for e in man["parameters"]:
        p[e["offset"] : e["offset"] + e["size"]] = [0.0 if v is None else v for v in e["value"]]

    def with_c(c):
        q = p.copy()
        q[table["plant.c"]["offset"]] = c
        return q

    bounded, peak = _escape_time(rhs, with_c(0.0), False, 600.0)
    assert bounded is None and peak < 20
    t_free, _ = _escape_time(rhs, with_c(0.1), False, 120.0)
    t_forced, _ = _escape_time(rhs, with_c(0.1), True, 120.0)
    assert 75 <= t_free <= 90 and 40 <= t_forced <= 50
    for c in (-0.1, 0.2, -0.2):
        t_c, _ = _escape_time(rhs, with_c(c), False, 120.0)
        assert t_c is not None and t_c < t_free


# ------------------------------------------------------------------ docs/spec.md: switch_fraction


@needs_cc
def test_switch_fraction_decision(paper_artifacts) -> None:
    """docs/spec.md: the sampled loop's quasi-sliding band is ~ mu dt = 0.15 wide; a threshold
    switch_fraction * epsilon below its floor never (or late) switches, one at or above the last
    reaching sample (0.193) switches while still reaching, 0.5 switches on the first in-band sample."""
    rows = {}
    for sf in (0.0, 0.05, 0.1, 0.5, 1.0):
        res = simulate(paper_artifacts, "nominal", "adaptive", overrides={"switch_fraction": sf})
        s = res.summary()
        k = np.flatnonzero(res.switched > 0.5)
        rows[sf] = (s["switch_time"], abs(res.sigma[k[0], 0]) if k.size else None, s)
        assert res.ok and s["guard_events"] == 0
    assert rows[0.0][0] is None and rows[0.05][0] is None  # 0 never switches; 0.015 is below the band
    assert rows[0.1][0] > 0.3  # late: waits for a sample with |sigma| <= 0.03
    t_half, sig_half, s_half = rows[0.5]
    t_one, sig_one, s_one = rows[1.0]
    assert t_one == pytest.approx(0.020) and sig_one > 0.15  # (22) literally: a reaching sample
    assert t_half == pytest.approx(0.021) and sig_half <= 0.15  # inside the band
    assert s_half["max_abs_sigma_after_switch"] < s_one["max_abs_sigma_after_switch"]
    assert s_half["iae"] == pytest.approx(s_one["iae"], rel=1e-4)
    # the band: per-sample jumps of ~ (mu + vhat) dt in sliding
    res = simulate(paper_artifacts, "nominal", "adaptive")
    late = res.t >= 1.0
    assert 0.15 <= np.abs(np.diff(res.sigma[late, 0])).max() <= 0.16


# ------------------------------------------------------------------ issue 11: names, numbers, SymPy bounds


@pytest.mark.parametrize(
    "bad", ["jac", "hess", "null", "a__b", "ab_", "k\n", "x\n", "_x", "1x", "x-1", "x" * 65, "é", "x y", ""]
)
def test_a_name_every_backend_refuses_is_refused(bad: str) -> None:
    from smcgen.core import rules

    with pytest.raises(SpecError, match=r"^plant\.states: expected a name"):
        rules.name(bad, "plant.states")


@pytest.mark.parametrize("good", ["x", "x1", "a_b", "a_b_c1", "X", "int", "double", "main", "x" * 64])
def test_a_name_every_backend_accepts_is_accepted(good: str) -> None:
    """C keywords are fine: a name is never a whole C identifier (always a prefix or a suffix)."""
    from smcgen.core import rules

    assert rules.name(good, "plant.states") == good
    x = ca.SX.sym("x")
    ca.Function(f"{good}_rhs", [x], [x])  # CasADi takes it with a suffix
    ca.Function(f"p_w_{good}", [x], [x])  # and as a scenario's part


def test_states_and_parameters_named_like_c_keywords_parse() -> None:
    raw = tomllib.loads(bi.SMALL.replace('states = ["x", "y"]', 'states = ["int", "y"]'))
    raw["plant"]["parameters"] = {"double": 1}
    raw["plant"]["dynamics"] = ["y", "-double*int**3 + u + w"]
    assert parse_spec(raw).plant.states == ("int", "y")


def test_the_runtime_rules_bound_times_before_they_overflow() -> None:
    """rules.scenario_values is the gate's too (--set scenario.dt=...): no OverflowError, exit 2."""
    from smcgen.core import rules

    base = {"t_final": 1.0, "dt": 0.001, "x0": [0.4, 0.2], "disturbance": ["0"]}
    for change, key in (
        ({"t_final": 1e9, "dt": 1e-310}, "t_final"),
        ({"t_final": 1e30, "dt": 1e-300}, "t_final"),
        ({"t_final": 2e9, "dt": 1e3}, "t_final"),
        ({"noise": {"power": 1e-4, "sample_time": 1e20, "seed": 1}}, "noise.sample_time"),
    ):
        with pytest.raises(SpecError, match=rf"^scenario\.s\.{key}: expected at most"):
            rules.scenario_values("s", {**base, **change}, 2, 1, False)
    assert rules.scenario_values("s", {**base, "t_final": 1e9, "dt": 1e3}, 2, 1, False).steps == 10**6


@pytest.mark.parametrize(
    "text",
    [
        "(3*x)**(10**12)",
        "sqrt(3)**(10**9)*x",
        "(x + y + 1)**(10**6)",
        "(x + y + x*y + 1)**60",
        "(x**1000)**1000",
        "x**(-10**12)",
        "(2*x)**1000 * (3*y)**1000 * (5*x*y)**1000",
        "sin((x + y + 1)**100)",
        "(1e300*x)**999",
    ],
)
def test_expressions_that_hung_sympy_are_refused_promptly(text: str) -> None:
    import time

    start = time.monotonic()
    with pytest.raises(SpecError, match=r"^w: column \d+: .*(exponent|terms|too large)"):
        parse_expr(text, {"x": X, "y": Y}, where="w")
    assert time.monotonic() - start < 2.0


@pytest.mark.parametrize(
    ("text", "terms"),
    [("x", 1), ("x + y", 2), ("(x + y)**2", 3), ("(x + y + 1)**10", 66), ("(x + y)*(x - y + 1)", 6),
     ("sin((x + y)**3) + x", 4), ("(x + y)**(5/2)", 3), ("1/(x + y)**3", 4)],
)  # fmt: skip
def test_expanded_terms_bounds_sympy_expand(text: str, terms: int) -> None:
    from smcgen.model.expr import expanded_terms

    e = parse_expr(text, {"x": X, "y": Y}, where="w")
    assert expanded_terms(e) == terms
    assert len(sp.Add.make_args(sp.expand(e))) <= terms


def test_the_limits_leave_room_for_real_plants() -> None:
    from smcgen.model.expr import MAX_EXPONENT, MAX_TERMS

    names = {"x": X, "y": Y}
    assert parse_expr("(x + 1)**(MAX)".replace("MAX", str(MAX_TERMS - 1)), names, where="w") is not None
    assert parse_expr(f"x**{MAX_EXPONENT} + sqrt(3)**{MAX_EXPONENT}*y + (3*x)**{MAX_EXPONENT}", names, where="w")
    assert parse_expr("exp(10**300)", names, where="w") is not None  # a constant: the spec refuses it as a double
