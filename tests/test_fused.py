"""The fused engine equals the loop engine bit for bit; the disturbance grid and its scaling."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import PAPER_SPEC, needs_cc, shared_artifacts, smcgen_run
from smcgen.core.errors import SpecError
from smcgen.engines.fused import CHUNKS, FusedHorizon, chunk_plan, disturbance_grid, fused_horizon
from smcgen.engines.interface import RunInputs
from smcgen.engines.simulator import band_limited_noise, simulate
from smcgen.runtime.loader import Artifacts

pytestmark = needs_cc

FIELDS = ("t", "x", "x_final", "u", "s", "sigma", "vhat", "mode", "guard", "switched")


def _same(a, b):
    for f in FIELDS:
        assert np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True), f
    assert (a.status, a.failed_at) == (b.status, b.failed_at)
    sa, sb = a.summary(), b.summary()
    for k in ("engine", "wall_s_per_run"):
        sa.pop(k), sb.pop(k)
    assert sa == sb


@pytest.fixture(scope="module")
def odd_artifacts(tmp_path_factory):
    """The paper spec with N = 1023 samples: odd, and not a multiple of any chunk or check span."""
    text = PAPER_SPEC.read_text().replace("t_final = 20.0", "t_final = 1.023")
    return shared_artifacts(tmp_path_factory, Path("odd.toml"), text)  # once per session (conftest)


@pytest.mark.parametrize("law", ["adaptive", "fixed", "reference", "barrier"])
@pytest.mark.parametrize("scenario", ["nominal", "noise_abrupt"])
def test_fused_is_bitwise_the_loop(paper_artifacts, law, scenario):
    loop = simulate(paper_artifacts, scenario, law, engine="loop")
    fused = simulate(paper_artifacts, scenario, law, engine="fused")
    assert fused.engine == "fused" and loop.ok
    _same(loop, fused)


def test_odd_horizon_and_overrides(odd_artifacts):
    kw = {"overrides": {"mu": 90.0, "va0": 0.5, "F": [[4.0, 6.0]]}, "x0": [0.3, -0.1, 0.4]}
    loop = simulate(odd_artifacts, "noise", "adaptive", engine="loop", **kw)
    fused = simulate(odd_artifacts, "noise", "adaptive", engine="fused", **kw)
    assert len(loop.t) == 1023
    _same(loop, fused)


def test_small_chunks_cover_any_horizon(odd_artifacts):
    """Chunks (7, 3) force every remainder path; the result is the loop's."""
    fh = FusedHorizon(odd_artifacts, "adaptive", chunks=(7, 3))
    ref = simulate(odd_artifacts, "nominal", "adaptive", engine="loop")
    from smcgen.engines.simulator import _disturbance_grid

    scen = odd_artifacts.scenario("nominal")
    x0 = np.array(scen["x0"])
    W3 = _disturbance_grid(odd_artifacts, scen, 1023, 1e-3)
    X, LOG, failed = fh.run(
        RunInputs(
            x0,
            odd_artifacts.initial_controller_state("adaptive"),
            odd_artifacts.parameter_vector({}, x0=x0),
            W3,
            np.zeros((1023, 3)),
            1e-3,
            1e8,
        )
    )
    assert failed is None
    assert np.array_equal(X[:-1], ref.x) and np.array_equal(X[-1], ref.x_final)
    assert np.array_equal(LOG[:, 0], ref.u[:, 0]) and np.array_equal(LOG[:, 2], ref.sigma[:, 0])


@pytest.mark.parametrize("N", [0, 1, 9, 10, 11, 999, 1000, 1001, 12345, 20000])
def test_chunk_plan_sums_to_N_largest_first(N):
    plan = chunk_plan(N, CHUNKS)
    assert sum(plan) == N
    assert plan == sorted(plan, reverse=True)
    assert all(k in (*CHUNKS, 1) for k in plan)
    assert plan.count(1) < 10 and all(plan.count(k) < 10 for k in CHUNKS[1:])


@pytest.mark.parametrize("engine", ["loop", "fused"])
def test_failure_semantics_are_the_same(odd_artifacts, engine):
    """A run that blows up stops with the same status, failed_at and rows in both engines."""
    # F = -50: the sliding surface is unstable, x grows like exp(51 t) until it leaves the bound
    for kw, what in (({}, "state bound"), ({"state_bound": float("inf")}, "not finite")):
        bad = {"overrides": {"F": [[-50, -50]]}, "force": True}  # not Hurwitz: the gate refuses unless forced
        loop = simulate(odd_artifacts, "nominal", "fixed", engine="loop", **bad, **kw)
        other = simulate(odd_artifacts, "nominal", "fixed", engine=engine, **bad, **kw)
        assert loop.summary()["forced"] == ["closed_loop_hurwitz", "p_solves_3"]
        assert loop.status.startswith("failed") and what in loop.status, loop.status
        assert 100 < loop.failed_at < 1000 and len(loop.t) == loop.failed_at + 1
        _same(loop, other)
    with pytest.raises(SpecError, match=r"scenario.nominal.x0\[0\]: expected a finite number, found nan"):
        simulate(odd_artifacts, "nominal", "fixed", engine=engine, x0=[np.nan, 0.0, 0.0])  # the gate refuses it
    nan = simulate(odd_artifacts, "nominal", "fixed", engine=engine, disturbance_amplitude=1e300, state_bound=np.inf)
    assert nan.failed_at is not None and nan.failed_at < 5 and ("nan" in nan.status or "not finite" in nan.status)
    # the state bound: the first sample whose next state leaves [-B, B]
    b = simulate(odd_artifacts, "nominal", "adaptive", engine=engine, state_bound=0.39)
    ref = simulate(odd_artifacts, "nominal", "adaptive", engine="loop")
    k = int(np.argmax(np.abs(np.vstack([ref.x[1:], ref.x_final])).max(axis=1) > 0.39))
    assert b.failed_at == k and "state bound" in b.status


def test_vm_fallback_runs_the_same_mx_functions(paper_artifacts):
    vm = Artifacts(paper_artifacts.folder, paper_artifacts.manifest, "vm", None, None)
    a = simulate(vm, "abrupt", "adaptive", engine="fused")
    b = simulate(paper_artifacts, "abrupt", "adaptive", engine="fused")
    assert a.backend == "vm"
    np.testing.assert_allclose(a.x, b.x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(a.u, b.u, rtol=1e-12, atol=1e-9)
    assert np.array_equal(a.mode, b.mode)


def test_fused_library_is_cached_by_content(paper_artifacts):
    from smcgen.artifacts.cache import cache_dir

    fused_horizon(paper_artifacts, "adaptive")
    sources = sorted((cache_dir() / "fused").glob("*/plasma_torch_fused_adaptive.c"))
    assert sources
    before = {p: p.stat().st_mtime_ns for p in sources}
    FusedHorizon(paper_artifacts, "adaptive")  # a new object: loads from the cache, writes nothing
    assert {p: p.stat().st_mtime_ns for p in sources} == before
    texts = [p.read_text() for p in sources]
    assert any(all(f"plasma_torch_fused_adaptive_{k}(" in t for k in CHUNKS) for t in texts)
    assert not any("malloc" in t for t in texts)


def test_disturbance_grid_is_amp_times_w_of_freq_t(paper_artifacts):
    g = disturbance_grid(paper_artifacts)
    f = paper_artifacts.function("plasma_torch_w_abrupt")
    fw = lambda t: f(t, g.theta0)  # noqa: E731  (w(t, theta): theta the spec's plant parameters)
    N, dt, amp, freq = 12000, 1e-3, 1.7, 0.6
    W3 = g.grid("plasma_torch_w_abrupt", N, dt, (amp,), (freq,))
    for k in (0, 1, 5000, 8333, 11999):
        for j, t in enumerate((k * dt, (k + 0.5) * dt, (k + 1) * dt)):
            assert W3[k, j] == amp * float(fw(freq * t))
    assert not W3.flags.writeable
    plain = g.grid("plasma_torch_w_abrupt", N, dt)
    assert plain[7000, 0] == float(fw(7.0))  # 5 < t < 10: the abrupt part


def test_scaled_disturbance_in_simulate(paper_artifacts):
    a = simulate(paper_artifacts, "nominal", "fixed", engine="fused", disturbance_amplitude=0.0)
    b = simulate(
        paper_artifacts, "nominal", "fixed", engine="fused", disturbance_amplitude=[0.0], disturbance_frequency=3.0
    )
    assert np.array_equal(a.x, b.x)  # no disturbance: the frequency does not matter
    c = simulate(paper_artifacts, "nominal", "fixed", engine="fused")
    assert not np.array_equal(a.x, c.x)
    with pytest.raises(SpecError, match="disturbance amplitude"):
        simulate(paper_artifacts, "nominal", disturbance_amplitude=[1.0, 2.0])
    with pytest.raises(SpecError, match="disturbance frequency"):
        simulate(paper_artifacts, "nominal", disturbance_frequency=float("nan"))


def test_noise_seed_override(paper_artifacts):
    a = simulate(paper_artifacts, "noise", "adaptive", engine="fused", noise_seed=7)
    b = simulate(paper_artifacts, "noise", "adaptive", engine="loop", noise_seed=7)
    _same(a, b)
    c = simulate(paper_artifacts, "noise", "adaptive", engine="fused")
    assert not np.array_equal(a.x, c.x)
    # the seed reaches the generator: y_0 = x_0 + n_0 gives the first s
    nz = band_limited_noise(20000, 3, 1e-3, 1e-4, 0.01, seed=7)
    quiet = simulate(paper_artifacts, "nominal", "adaptive", engine="fused", x0=np.array([0.4, 0.2, 0.2]) + nz[0])
    assert a.s[0, 0] == pytest.approx(quiet.s[0, 0], rel=1e-12)
    with pytest.raises(SpecError, match="no noise table"):
        simulate(paper_artifacts, "nominal", noise_seed=3)
    with pytest.raises(SpecError, match="non-negative integer"):
        simulate(paper_artifacts, "noise", noise_seed=-1)


def test_cli_engine_fused(tmp_path, paper_artifacts):
    import json
    import sys

    out = tmp_path / "out"
    res = smcgen_run(
        [
            sys.executable,
            "-m",
            "smcgen",
            "simulate",
            str(PAPER_SPEC),
            "--engine",
            "fused",
            "--artifacts",
            str(paper_artifacts.folder),  # current: the command runs them, generates nothing
            "-o",
            str(out),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["engine"] == "fused" and summary["status"] == "ok" and summary["steps"] == 20000


@needs_cc
def test_a_zero_disturbance_grid_is_zero(tmp_path):
    """A disturbance written "0" is a structurally zero CasADi output: the compiled grid writes no entry of
    its buffer, so the grid must start from zeros (it was np.empty: garbage, runs that differed run to run)."""
    from conftest import ROOT
    from smcgen.build.pipeline import generate
    from smcgen.runtime.loader import load_artifacts

    art = load_artifacts(generate(ROOT / "tests" / "specs" / "double_integrator.toml", tmp_path / "di", quiet=True))
    assert art.backend == "compiled"
    grid = disturbance_grid(art)
    for _ in range(3):
        W = grid.grid("double_integrator_w_nominal", 5000, 1e-3, (1.0,), (1.0,))
        assert W.shape == (5000, 3) and not W.any()
    a, b = (simulate(art, "nominal") for _ in range(2))
    assert np.array_equal(a.x, b.x)


@needs_cc
def test_result_arrays_are_reused_only_when_nothing_refers_to_them(paper_artifacts):
    """The native engine writes a run into the last run's arrays only when no result, view or slice of
    them is alive: a kept result never changes, a dropped one's memory is used again."""
    data = lambda res: res.x.__array_interface__["data"][0]  # noqa: E731
    a = simulate(paper_artifacts, engine="fused")
    kept = a.x.copy(), a.u.copy()
    b = simulate(paper_artifacts, engine="fused", overrides={"mu": 120})
    assert data(a) != data(b)  # a is alive: not reused
    assert np.array_equal(a.x, kept[0]) and np.array_equal(a.u, kept[1])
    where = data(b)
    del b
    c = simulate(paper_artifacts, engine="fused", overrides={"mu": 120})
    assert data(c) == where  # b is gone: its memory is used again
    u = c.u  # a view of the log keeps it alive
    del c
    d = simulate(paper_artifacts, engine="fused")
    assert data(d) != where and np.array_equal(d.x, a.x) and np.array_equal(d.u, a.u)
    assert not np.array_equal(u, d.u)  # the view still holds the mu = 120 run


@needs_cc
@pytest.mark.parametrize("switching", ["sign", "sat", "tanh"])
@pytest.mark.parametrize("law", ["adaptive", "super_twisting"])
def test_the_native_loop_compiled_for_the_codes_is_bitwise_the_loop(paper_artifacts, switching, law):
    """The C loop compiled for the run's switching function and guard gives the generic step's numbers, bit for bit."""
    from smcgen.engines.native import coded_values, native_horizon
    from smcgen.engines.steps import structure_of

    ov = {"switching": switching} if switching == "sign" else {"switching": switching, "boundary_layer": 0.05}
    a = simulate(paper_artifacts, "abrupt", law, engine="loop", overrides=ov)
    b = simulate(paper_artifacts, "abrupt", law, engine="fused", overrides=ov)
    for name in ("x", "u", "s", "sigma", "vhat", "mode", "guard", "switched"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    scaled = {"disturbance_amplitude": 1.7, "disturbance_frequency": 0.6}  # w inside the sample function
    a = simulate(paper_artifacts, "abrupt", law, engine="loop", overrides=ov, **scaled)
    b = simulate(paper_artifacts, "abrupt", law, engine="fused", overrides=ov, **scaled)
    assert a.x.tobytes() == b.x.tobytes() and a.u.tobytes() == b.u.tobytes()
    rv = paper_artifacts.resolve(law, "abrupt", ov)
    coded = coded_values(paper_artifacts, rv.p)
    names = {e["offset"]: e["name"] for e in paper_artifacts.manifest["parameters"]}
    assert {names[o] for o, _ in coded} == {"switching", "guard"}
    nh = native_horizon(paper_artifacts, structure_of(paper_artifacts, law), "plasma_torch_w_abrupt", coded)
    other = np.array(rv.p, float)
    other[next(o for o, _ in coded if names[o] == "switching")] += 1
    X, LOG = nh.buffers(10)
    with pytest.raises(ValueError, match="compiled for p"):
        nh.run(np.zeros(3), np.zeros(3), other, np.zeros(3), np.ones(1), np.ones(1), None, None, None,
               1e-3, 10, 1e8, X, LOG)  # fmt: skip


@pytest.mark.parametrize("engine", ["loop", "fused"])
def test_a_repeated_run_reuses_its_plan_and_gives_the_same_numbers(paper_artifacts, engine):
    """simulate() builds a run's inputs and engine once per resolved numbers: the same call again reuses them
    (no new plan), other numbers get their own; every result stays its own and the plan's inputs are read-only."""
    import smcgen.engines.simulator as sim

    sim._PLANS.clear()  # this test's plans only (the memo is the process's)
    first = simulate(paper_artifacts, "noise", engine=engine)
    kept = first.x.copy()
    plans = dict(sim._PLANS)
    again = simulate(paper_artifacts, "noise", engine=engine)
    assert list(sim._PLANS) == list(plans) and all(sim._PLANS[k] is plans[k] for k in plans)  # reused, none added
    assert np.array_equal(again.x, kept) and np.array_equal(first.x, kept)
    plan = next(pl for pl in sim._PLANS.values() if pl.scenario == "noise" and pl.rv.law == first.law)
    other = "fused" if engine == "loop" else "loop"
    simulate(paper_artifacts, "noise", engine=other)  # the same numbers, the other engine: a plan of its own
    runs = [pl.run for pl in sim._PLANS.values() if pl.rv is plan.rv]
    assert len(runs) == 2 and sum(isinstance(r, sim._LoopRun) for r in runs) == 1
    assert not plan.NZ.flags.writeable and not again.t.flags.writeable
    other = simulate(paper_artifacts, "noise", engine=engine, overrides={"mu": 120})
    assert any(pl.rv is not plan.rv and pl.scenario == "noise" for pl in sim._PLANS.values())
    assert not np.array_equal(other.u, first.u) and np.array_equal(first.x, kept)
