"""Batches and Monte Carlo: a sweep gives each run's simulate() summary, on any executor."""

from __future__ import annotations

import concurrent.futures as cf
import json

import numpy as np
import pytest

from conftest import PAPER_SPEC, needs_cc, smcgen_cli
from smcgen.apps.sweep import DEFAULT_METRICS, monte_carlo_runs, sweep
from smcgen.core.errors import SpecError
from smcgen.engines.simulator import simulate

pytestmark = needs_cc

RUNS = [
    {},
    {"x0": [0.3, -0.1, 0.5], "overrides": {"mu": 120.0, "va0": 0.4}},
    {"disturbance_amplitude": 2.5, "disturbance_frequency": 0.7},
    {"scenario": "noise", "noise_seed": 11},
    {"law": "fixed", "overrides": {"v": 0.5}},
    {"disturbance_amplitude": 1e12},  # fails numerically (leaves the state bound): a result, not an error
    {"overrides": {"F": [[-50, -50]]}},  # A11 - A12 F not Hurwitz: refused by the design checks, never run
    {"overrides": {"mu": -5}},  # breaks a rule of the spec: refused
]


def _expected(art, run):
    if run.get("overrides", {}).get("F") == [[-50, -50]] or run.get("overrides", {}).get("mu") == -5:
        return None  # refused: compared by status below
    res = simulate(
        art,
        run.get("scenario", "nominal"),
        run.get("law"),
        overrides=run.get("overrides"),
        x0=run.get("x0"),
        disturbance_amplitude=run.get("disturbance_amplitude", 1.0),
        disturbance_frequency=run.get("disturbance_frequency", 1.0),
        noise_seed=run.get("noise_seed"),
    )
    s = res.summary()
    return {k: s[k] for k in DEFAULT_METRICS}


@pytest.fixture(scope="module")
def serial(paper_artifacts):
    return sweep(paper_artifacts, RUNS, workers=1, progress=False)


def test_each_run_is_its_simulation(paper_artifacts, serial):
    assert [r["run"] for r in serial] == list(range(len(RUNS)))
    for run, got in zip(RUNS, serial, strict=True):
        want = _expected(paper_artifacts, run)
        if want is not None:
            assert {k: got[k] for k in DEFAULT_METRICS} == want
    assert serial[5]["status"].startswith("failed") and serial[0]["status"] == "ok"
    assert serial[6]["status"].startswith("refused: the design fails") and "closed_loop_hurwitz" in serial[6]["status"]
    assert serial[7]["status"] == "refused: controller.mu: expected a positive number, found -5"
    assert serial[6]["iae"] is None and serial[7]["reach_time"] is None
    assert serial[2]["iae"] != serial[0]["iae"] and serial[3]["iae"] != serial[0]["iae"]


def test_default_process_pool_gives_the_same(paper_artifacts, serial):
    assert sweep(paper_artifacts, RUNS, progress=False, batch_size=2) == serial


def test_thread_pool_gives_the_same(paper_artifacts, serial):
    """Buffers are per thread: concurrent runs in one process do not share work memory."""
    with cf.ThreadPoolExecutor(4) as ex:
        got = sweep(paper_artifacts, RUNS * 3, executor=ex, batch_size=1, progress=False)
    assert [{k: v for k, v in r.items() if k != "run"} for r in got] == [
        {k: v for k, v in r.items() if k != "run"} for r in serial * 3
    ]


def test_dask_local_cluster(paper_artifacts, serial):
    distributed = pytest.importorskip("distributed", reason="dask[distributed] is not installed (extra 'dask')")
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        got = sweep(paper_artifacts.folder, RUNS, executor=client, batch_size=2, progress=False)
    assert got == serial


def test_keep_results_and_custom_metrics(paper_artifacts):
    runs = RUNS[:2]
    kept = sweep(paper_artifacts, runs, workers=1, keep_results=True, progress=False)
    assert np.array_equal(
        kept[1]["result"].x,
        simulate(paper_artifacts, x0=runs[1]["x0"], overrides=runs[1]["overrides"], engine="fused").x,
    )
    light = sweep(paper_artifacts, runs, workers=1, progress=False)
    assert "result" not in light[0]
    custom = sweep(
        paper_artifacts,
        runs,
        workers=1,
        progress=False,
        metrics=lambda res: {"peak_sigma": float(np.abs(res.sigma).max())},
    )
    assert set(custom[0]) == {"run", "peak_sigma"}


def test_a_lazy_generator_of_runs(paper_artifacts):
    gen = ({"overrides": {"mu": 100.0 + i}} for i in range(5))
    got = sweep(paper_artifacts, gen, workers=1, progress=False, metrics=["iae"])
    assert [r["run"] for r in got] == list(range(5))
    assert len({r["iae"] for r in got}) == 5


@pytest.mark.parametrize(
    ("runs", "needle"),
    [
        ([{}, {"mu": 3}], "run 1: unknown key 'mu'"),
        ([{"overrides": {"nope": 1}}], "run 0: nope: not a key of this spec"),
        ([{"overrides": {"exponent": [7, 5]}}], "run 0: exponent: structural"),
        ([{"scenario": "missing"}], "run 0: --scenario"),
        (["x"], "run 0: expected a dict"),
    ],
)
def test_bad_runs_name_the_run(paper_artifacts, runs, needle):
    with pytest.raises(SpecError, match=needle):
        sweep(paper_artifacts, runs, workers=1, progress=False)


def test_unknown_metric(paper_artifacts):
    with pytest.raises(SpecError, match="not a summary key"):
        sweep(paper_artifacts, [{}], workers=1, progress=False, metrics=["iae", "speed"])


def test_monte_carlo_runs_are_reproducible_and_in_range(paper_artifacts):
    a = monte_carlo_runs(
        paper_artifacts,
        50,
        seed=3,
        scenario="noise",
        x0_spread=0.1,
        amplitude=(0.5, 2.0),
        frequency=(1.0, 1.5),
        vary={"mu": (100, 200), "va0": (0.1, 0.3)},
        noise_seeds=True,
    )
    assert a == monte_carlo_runs(
        paper_artifacts,
        50,
        seed=3,
        scenario="noise",
        x0_spread=0.1,
        amplitude=(0.5, 2.0),
        frequency=(1.0, 1.5),
        vary={"mu": (100, 200), "va0": (0.1, 0.3)},
        noise_seeds=True,
    )
    x0 = np.array([r["x0"] for r in a])
    assert np.all(np.abs(x0 - [0.4, 0.2, 0.2]) <= 0.1) and x0.std(axis=0).min() > 0.03
    assert all(0.5 <= r["disturbance_amplitude"] <= 2 and 100 <= r["overrides"]["mu"] <= 200 for r in a)
    assert [r["noise_seed"] for r in a] == list(range(3, 53))
    with pytest.raises(SpecError, match=r"vary F=1:2: controller.F: expected a 1 x 2 matrix"):
        monte_carlo_runs(paper_artifacts, 2, vary={"F": (1, 2)})
    with pytest.raises(SpecError, match=r"vary mu=-10:-1: controller.mu: expected a positive number"):
        monte_carlo_runs(paper_artifacts, 2, vary={"mu": (-10, -1)})
    with pytest.raises(SpecError, match="no noise table"):
        monte_carlo_runs(paper_artifacts, 2, noise_seeds=True)


def _cli(*args, cwd=None):
    """``smcgen ARGS`` in this process (the exit status, stdout and stderr a process would give)."""
    return smcgen_cli(*args, cwd=cwd)


def test_cli_sweep_writes_table_and_summary(tmp_path, paper_artifacts):
    out = tmp_path / "sw"
    res = _cli(
        "sweep",
        PAPER_SPEC,
        "--artifacts",
        paper_artifacts.folder,
        "--samples",
        "8",
        "--seed",
        "2",
        "--x0-spread",
        "0.05",
        "--amplitude",
        "0.5:1.5",
        "--vary",
        "mu=120:180",
        "--workers",
        "1",
        "--no-progress",
        "-o",
        out,
    )
    assert res.returncode == 0, res.stderr
    lines = (out / "runs.csv").read_text().splitlines()
    assert len(lines) == 9
    header = lines[0].split(",")
    for col in ("run", "x0_x", "x0_z", "disturbance_amplitude", "mu", "status", "iae", "final_state_y"):
        assert col in header
    summary = json.loads((out / "sweep.json").read_text())
    assert summary["runs"] == 8 and summary["ok"] == 8 and summary["monte_carlo"]["seed"] == 2
    assert summary["metrics"]["iae"]["min"] <= summary["metrics"]["iae"]["median"] <= summary["metrics"]["iae"]["max"]
    # the same runs from a file give the same table
    runs = monte_carlo_runs(paper_artifacts, 8, seed=2, x0_spread=0.05, amplitude=(0.5, 1.5), vary={"mu": (120, 180)})
    (tmp_path / "runs.json").write_text(json.dumps(runs))
    res = _cli(
        "sweep",
        PAPER_SPEC,
        "--artifacts",
        paper_artifacts.folder,
        "--runs",
        tmp_path / "runs.json",
        "--workers",
        "1",
        "--no-progress",
        "-o",
        tmp_path / "sw2",
    )
    assert res.returncode == 0, res.stderr
    assert (tmp_path / "sw2" / "runs.csv").read_text() == (out / "runs.csv").read_text()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        ((), "either --runs FILE or --samples N"),
        (("--samples", "2", "--vary", "mu"), "NAME=LO:HI"),
        (("--samples", "2", "--amplitude", "2:1"), "LO <= HI"),
        (("--samples", "2", "--vary", "zeta=1:2"), "zeta: not a key of this spec"),
        (("--samples", "2", "--vary", "mu=-10:-1"), "controller.mu: expected a positive number"),
        (("--samples", "0"), "positive integer"),
    ],
)
def test_cli_sweep_bad_usage(tmp_path, paper_artifacts, args, needle):
    res = _cli("sweep", PAPER_SPEC, "--artifacts", paper_artifacts.folder, *args, "-o", tmp_path / "out")
    assert res.returncode == 2, res.stderr
    assert needle in res.stderr and "Traceback" not in res.stderr
    assert not (tmp_path / "out").exists()


def test_cli_sweep_never_writes_into_the_repository(tmp_path):
    """Without --artifacts and with no current generated/<name>, the artifacts go to the cache."""
    spec = tmp_path / "pt.toml"
    spec.write_text(PAPER_SPEC.read_text().replace("t_final = 20.0", "t_final = 0.5"))
    res = _cli("sweep", spec, "--samples", "2", "--workers", "1", "--no-progress", "-o", tmp_path / "out", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert not (tmp_path / "generated").exists()
    assert (tmp_path / "out" / "runs.csv").is_file()


_FAULTS = r"""
import contextlib, json, resource, sys
from smcgen.apps import sweep as S
from smcgen.runtime.loader import load_artifacts
art = load_artifacts(sys.argv[1])
runs = S.monte_carlo_runs(art, 60, seed=1, x0_spread=0.1, vary={"mu": (100.0, 200.0)})
S.sweep(art, runs[:10], workers=1, progress=False)
def faults():
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    rows = S.sweep(art, runs, workers=1, progress=False)
    return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / len(runs), rows
held, rows = faults()
S._heap_for_runs = contextlib.nullcontext
trimmed, rows_trimmed = faults()
print(json.dumps({"held": held, "trimmed": trimmed, "same": rows == rows_trimmed}))
"""


@needs_cc
def test_a_dask_workers_trim_threshold_does_not_fault_every_run_in_again(paper_artifacts):
    """With ``MALLOC_TRIM_THRESHOLD_=65536`` (what a Dask nanny gives its workers) glibc hands each run's freed
    arrays back to the system; a batch holds them (``_heap_for_runs``): a few page faults a run, not hundreds,
    and the same rows."""
    import os
    import subprocess
    import sys

    env = dict(os.environ, MALLOC_TRIM_THRESHOLD_="65536")
    out = subprocess.run([sys.executable, "-c", _FAULTS, str(paper_artifacts.folder)], env=env,
                         capture_output=True, text=True, check=True, timeout=300)  # fmt: skip
    got = json.loads(out.stdout)
    assert got["same"]
    assert got["trimmed"] > 100, got  # the cost the batch avoids is there without it
    # held: the batch's first runs fault their arrays in once (the heap is trimmed after each batch), about
    # 400 pages over the batch's 60 runs; trimmed: every run faults them in, 550 a run
    assert got["held"] < got["trimmed"] / 10, got
