"""The main toolchain (`smcgen simulate`) against the independent NumPy
implementation (tests/independent.py), sample by sample.

Each (spec, scenario, law) is simulated once by each side (module-scoped
fixture; the toolchain's command runs in process through smcgen.cli.main, as
`python -m smcgen simulate` runs it, one artifacts folder per spec). Compared:
  * the first 200 samples of trajectory.csv to 1e-9 relative;
  * the whole run loosely (1e-6 relative), up to the first sample at which a
    discrete decision of the controller (a sign of sigma, a threshold of the
    gain logic) is within 1e-9 of flipping, or the barrier (24) is within 1e-5
    of its pole: past such a sample rounding differences are legitimately
    amplified;
  * summary.json: steps, dt, law, status, reach_time, switch_time,
    final_state, guard_events (and, in a separate test, the other metrics).

The paper spec is copied with t_final = 5 (scenario abrupt: 6, so that the
abrupt change at t = 5 is in the run); the specs of tests/specs are used as
they are (a few seconds each).
"""

from __future__ import annotations

import csv
import functools
import importlib.util
import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest


def _toolchain_present() -> bool:
    spec = importlib.util.find_spec("smcgen")
    if spec is None or not spec.submodule_search_locations:
        return False
    return any((Path(p) / "__main__.py").exists() for p in spec.submodule_search_locations)


pytestmark = pytest.mark.skipif(
    importlib.util.find_spec("smcgen") is None or not _toolchain_present(),
    reason="the main toolchain (package smcgen with `python -m smcgen`) is not installed yet",
)

sys.path.insert(0, str(Path(__file__).resolve().parent))

from conftest import run_split, smcgen_run  # noqa: E402
from independent import simulate, summarize  # noqa: E402
from plants import CASES  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent

PAPER_T_FINAL = {"nominal": 5.0, "noise": 5.0, "abrupt": 6.0}
PAPER_LAWS = ["adaptive", "fixed", "barrier", "reference"]

RUNS: list[tuple[str, str, str]] = [("plasma_torch", sc, law) for sc in PAPER_T_FINAL for law in PAPER_LAWS]
for _name in ("coupled4", "pendulum", "dcmotor"):
    for _sc in CASES[_name].scenarios:
        for _law in CASES[_name].laws:
            RUNS.append((_name, _sc, _law))

STRICT_SAMPLES = 200
MARGIN_MIN = 1e-9  # a decision closer than this to flipping ends the loose comparison
GAP_MIN = 1e-5  # eps - |sigma| below this (barrier (24) near its pole) ends it too


def _t_final(name: str, scenario: str) -> float:
    if name == "plasma_torch":
        return PAPER_T_FINAL[scenario]
    return float(CASES[name].scenarios[scenario]["t_final"])


def _toolchain_run(spec: Path, scenario: str, law: str, out: Path, artifacts: Path, t_final: float | None) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "smcgen",
        "simulate",
        str(spec),
        "--scenario",
        scenario,
        "--law",
        law,
        "-o",
        str(out),
        "--artifacts",
        str(artifacts),
        *(["--set", f"scenario.t_final={t_final!r}"] if t_final is not None else []),
    ]
    t0 = time.perf_counter()
    proc = smcgen_run(
        cmd, capture_output=True, text=True, cwd=ROOT
    )  # in process: a fresh interpreter costs its imports
    res = {
        "cmd": cmd,
        "rc": proc.returncode,
        "stdout": proc.stdout,
        "stderr": proc.stderr,
        "wall": time.perf_counter() - t0,
    }
    traj, summ = out / "trajectory.csv", out / "summary.json"
    if traj.exists():
        with open(traj, newline="") as fh:
            res["header"] = next(csv.reader(fh))
        res["data"] = np.loadtxt(traj, delimiter=",", skiprows=1, ndmin=2)
    if summ.exists():
        res["summary"] = json.loads(summ.read_text())
    return res


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    # both sides once per session, one part per spec: the xdist workers share the specs out, and a worker
    # that runs tests of this file reads the parts the other computed
    names = list(dict.fromkeys(r[0] for r in RUNS))
    out: dict = {}
    for part in run_split(tmp_path_factory, "against_independent", [functools.partial(_results, n) for n in names]):
        out.update(part)
    return {key: out[key] for key in RUNS}


def _results(name: str, base: Path) -> dict:
    """Both sides of the runs of spec ``name``: one spec copy and one artifacts folder."""
    case = CASES[name]
    spec = base / f"{name}.toml"
    # the paper's spec as written (its artifacts are the ones the other tests generate: the generation cache's),
    # its runs shortened by the gate's scenario.t_final
    spec.write_text(case.spec.read_text())
    shorten = PAPER_T_FINAL if name == "plasma_torch" else {}
    runs = [(i, key) for i, key in enumerate(RUNS) if key[0] == name]
    mine = {}
    for _, key in runs:  # the independent side
        _, sc, law = key
        scen = dict(case.scenarios[sc], t_final=_t_final(name, sc))
        mine[key] = simulate(case.plant, case.ctrl, scen, law)
    # the toolchain's side, one command after the other (the first generates the artifacts)
    theirs = {
        key: _toolchain_run(spec, key[1], key[2], base / f"out_{i}", base / f"artifacts_{name}", shorten.get(key[1]))
        for i, key in runs
    }
    return {key: (theirs[key], mine[key]) for _, key in runs}


def _get(results, key):
    theirs, mine = results[key]
    if theirs["rc"] != 0 or "data" not in theirs:
        pytest.fail(
            f"`{' '.join(theirs['cmd'])}` exited {theirs['rc']}\nstdout:\n{theirs['stdout'][-3000:]}\n"
            f"stderr:\n{theirs['stderr'][-3000:]}"
        )
    return theirs, mine


def _columns(name: str) -> list[str]:
    p = CASES[name].plant
    m = p.m
    return (
        ["t", *p.states]
        + [f"u{i + 1}" for i in range(m)]
        + [f"s{i + 1}" for i in range(m)]
        + [f"sigma{i + 1}" for i in range(m)]
        + ["vhat", "mode"]
    )


def _mine_matrix(mine: dict) -> np.ndarray:
    return np.column_stack([mine["t"], mine["x"], mine["u"], mine["s"], mine["sigma"], mine["vhat"], mine["mode"]])


def _clean_samples(mine: dict) -> int:
    """Samples 0..K-1 at which no decision was near flipping (see module doc)."""
    bad = np.flatnonzero((mine["margin"] < MARGIN_MIN) | (mine["gap"] < GAP_MIN))
    return int(bad[0]) if bad.size else mine["N"]


def _compare(theirs_data, mine_mat, cols, upto, rtol, atol_factor, what):
    scale = np.max(np.abs(mine_mat), axis=0)
    for j, col in enumerate(cols):
        a, b = theirs_data[:upto, j], mine_mat[:upto, j]
        try:
            np.testing.assert_allclose(a, b, rtol=rtol, atol=atol_factor * scale[j])
        except AssertionError as exc:
            bad = np.flatnonzero(~np.isclose(a, b, rtol=rtol, atol=atol_factor * scale[j]))
            raise AssertionError(
                f"{what}: column {col!r} differs first at sample {bad[0]} "
                f"(smcgen {a[bad[0]]!r}, independent {b[bad[0]]!r})\n{exc}"
            ) from None


def _ids(key):
    return "-".join(key)


@pytest.mark.parametrize("key", RUNS, ids=[_ids(k) for k in RUNS])
def test_trajectory_layout(results, key):
    theirs, mine = _get(results, key)
    assert theirs["header"] == _columns(key[0])
    assert theirs["data"].shape == (mine["N"], len(_columns(key[0])))
    np.testing.assert_allclose(theirs["data"][:, 0], mine["t"], rtol=1e-15, atol=0)


@pytest.mark.parametrize("key", RUNS, ids=[_ids(k) for k in RUNS])
def test_first_samples_agree_tightly(results, key):
    theirs, mine = _get(results, key)
    upto = min(STRICT_SAMPLES, mine["N"])
    _compare(theirs["data"], _mine_matrix(mine), _columns(key[0]), upto, 1e-9, 1e-12, f"first {upto} samples")


@pytest.mark.parametrize("key", RUNS, ids=[_ids(k) for k in RUNS])
def test_whole_run_agrees_loosely(results, key):
    theirs, mine = _get(results, key)
    upto = _clean_samples(mine)
    assert upto >= min(STRICT_SAMPLES, mine["N"]), "a decision is near flipping in the first samples"
    _compare(
        theirs["data"], _mine_matrix(mine), _columns(key[0]), upto, 1e-6, 1e-8, f"samples 0..{upto - 1} of {mine['N']}"
    )


def _event_indices(ev, dt):
    """guard_events as sample indices: a list of k, a list of t_k, or a count."""
    if isinstance(ev, int):
        return ev
    ev = list(ev)
    if all(isinstance(e, int) for e in ev):
        return ev
    return [int(round(float(e) / dt)) for e in ev]


def _same_time(a, b, dt):
    if a is None or b is None:
        return a is None and b is None
    return abs(float(a) - float(b)) <= 1e-9 * max(1.0, abs(float(b))) and abs(a - b) < dt / 2


@pytest.mark.parametrize("key", RUNS, ids=[_ids(k) for k in RUNS])
def test_summary_agrees(results, key):
    theirs, mine = _get(results, key)
    summ = theirs.get("summary")
    assert summ is not None, "summary.json missing"
    name, sc, law = key
    ctrl = CASES[name].ctrl
    ref = summarize(mine, ctrl)
    dt = mine["dt"]
    assert summ["law"] == law
    assert summ["status"] == "ok"
    assert summ["steps"] == mine["N"]
    assert summ["dt"] == pytest.approx(dt, rel=1e-15)
    K = _clean_samples(mine)
    # reach and switch happen early; compare them when they fall in the clean part
    for field in ("reach_time", "switch_time"):
        if ref[field] is None or ref[field] / dt < K:
            assert _same_time(summ[field], ref[field], dt), (field, summ[field], ref[field])
    ev = _event_indices(summ["guard_events"], dt)
    if isinstance(ev, int):
        if K == mine["N"]:
            assert ev == len(ref["guard_events"])
    else:
        assert [e for e in ev if e < K] == [e for e in ref["guard_events"] if e < K]
    if K == mine["N"]:
        scale = float(np.max(np.abs(mine["x"])))
        np.testing.assert_allclose(summ["final_state"], ref["final_state"], rtol=1e-6, atol=1e-8 * scale)


@pytest.mark.parametrize("key", RUNS, ids=[_ids(k) for k in RUNS])
def test_summary_metrics_agree(results, key):
    """The integral metrics of CONTRACT.md section 4 (sums over the rows k = 0..N-1)."""
    theirs, mine = _get(results, key)
    summ = theirs.get("summary") or {}
    if _clean_samples(mine) < mine["N"]:
        pytest.skip("a decision is near flipping in this run: whole-run metrics are not comparable")
    ref = summarize(mine, CASES[key[0]].ctrl)
    for field in ("iae", "ise", "control_energy", "control_total_variation"):
        assert summ.get(field) == pytest.approx(ref[field], rel=1e-6), field
    assert summ.get("guard_episodes") == ref["guard_episodes"]
    if ref["max_abs_sigma_after_switch"] is None:
        assert summ.get("max_abs_sigma_after_switch") is None
    else:
        assert summ.get("max_abs_sigma_after_switch") == pytest.approx(ref["max_abs_sigma_after_switch"], rel=1e-6)
