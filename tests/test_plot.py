"""smcgen.apps.plot: figures drawn from result folders (synthetic ones, and one real `smcgen simulate` result)."""

from __future__ import annotations

import csv
import io
import json
import logging
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from smcgen.apps import plot as P
from smcgen.core.errors import SmcgenError, SmcgenIOError, SpecError

ROOT = Path(__file__).resolve().parents[1]
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def make_result(
    folder: Path,
    n: int,
    m: int,
    rows: int = 4000,
    *,
    ref: bool = False,
    ucmd: bool = False,
    states: list[str] | None = None,
    summary: dict | None = None,
    failed_at: int | None = None,
) -> Path:
    """A result folder as `smcgen simulate` writes it (CONTRACT.md 4, 5.2, 5.3), with made-up numbers."""
    dt, eps = 0.001, 0.3
    t = np.arange(rows) * dt
    names = states or [f"q{i + 1}" for i in range(n)]
    rng = np.random.default_rng(0)
    decay = np.exp(-2 * t)[:, None]
    r = 0.2 * np.sin(t[:, None] + np.arange(n)) if ref else np.zeros((rows, n))
    x = r + (0.5 + 0.1 * np.arange(n)) * decay + 1e-3 * rng.standard_normal((rows, n))
    chatter = np.where(np.arange(rows) % 2 == 0, 1.0, -1.0)[:, None]
    s = 3.0 * np.exp(-40 * t)[:, None] + 0.05 * chatter * np.ones((1, m))
    sigma = s + 0.01 * np.sin(t)[:, None]
    cmd = -100 * chatter * np.ones((1, m)) - 200 * decay
    u = np.clip(cmd, -150, 150) if ucmd else cmd
    reach = int(np.flatnonzero(np.linalg.norm(sigma, axis=1) <= eps)[0])
    mode = (np.arange(rows) > reach + 1).astype(float)
    vhat = np.where(mode > 0, np.abs(sigma[:, 0]) / (eps - np.abs(sigma[:, 0])), 0.2 + 0.3 * t)
    cols = [t[:, None], x] + ([r] if ref else []) + [u] + ([cmd] if ucmd else []) + [s, sigma, vhat[:, None]]
    cols.append(mode[:, None])
    header = (
        ["t", *names]
        + ([f"ref_{k}" for k in names] if ref else [])
        + [f"u{i}" for i in range(1, m + 1)]
        + ([f"ucmd{i}" for i in range(1, m + 1)] if ucmd else [])
        + [f"s{i}" for i in range(1, m + 1)]
        + [f"sigma{i}" for i in range(1, m + 1)]
        + ["vhat", "mode"]
    )
    data = np.column_stack(cols)
    if failed_at is not None:
        data = data[: failed_at + 1]
        data[failed_at, 1] = np.inf
    folder.mkdir(parents=True, exist_ok=True)
    np.savetxt(folder / "trajectory.csv", data, fmt="%.17g", delimiter=",", header=",".join(header), comments="")
    summ = {
        "law": "adaptive",
        "engine": "loop",
        "scenario": "nominal",
        "steps": len(data),
        "dt": dt,
        "status": "ok" if failed_at is None else f"failed: state {names[0]} is not finite at sample {failed_at}",
        "reach_time": float(t[reach]),
        "switch_time": float(t[reach + 1]),
        "peak_abs_u": float(np.abs(u).max()),
        "epsilon": eps,
    }
    summ.update(summary or {})
    summ = {k: v for k, v in summ.items() if v != "DROP"}
    (folder / "summary.json").write_text(json.dumps(summ))
    return folder


def make_sweep(folder: Path, runs: int = 60) -> Path:
    rng = np.random.default_rng(1)
    folder.mkdir(parents=True, exist_ok=True)
    header = ["run", "x0_x", "mu", "status", "failed_at", "reach_time", "iae", "ise", "control_energy", "peak_abs_u"]
    with (folder / "runs.csv").open("w", newline="") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(header)
        for i in range(runs):
            status = "ok" if i % 10 else ("failed: state x is not finite at sample 12 (t = 0.012)" if i else "refused")
            reach = "" if i % 7 == 0 else repr(float(rng.uniform(0.01, 0.04)))
            w.writerow(
                [i, rng.uniform(0.3, 0.5), rng.uniform(100, 200), status, "", reach]
                + [repr(float(v)) for v in (rng.uniform(2, 4), rng.uniform(1, 2), 10 ** rng.uniform(3, 7))]
                + [repr(float(rng.uniform(100, 200)))]
            )
    return folder


def png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == PNG_MAGIC, f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


def assert_pngs(paths: list[Path]) -> None:
    assert paths
    for p in paths:
        assert p.is_file() and p.stat().st_size > 5_000, p
        w, h = png_size(p)
        assert 500 <= w <= 2000 and 200 <= h <= 2000, (p, w, h)


def render(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def assert_png_bytes(data: bytes) -> None:
    assert data[:8] == PNG_MAGIC and len(data) > 5_000


def lines(ax) -> list:
    return list(ax.get_lines())


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 8, 9, 12])
def test_states_figure_has_one_axes_per_state(tmp_path: Path, n: int) -> None:
    data = P.load_result(make_result(tmp_path / "r", n, 1, rows=300))
    fig = P.states_figure(data)
    assert len(fig.axes) == n
    assert [ax.get_ylabel() for ax in fig.axes] == data.states
    w, h = fig.get_size_inches() * fig.dpi
    assert h / max(1, -(-n // (1 if n <= 4 else 2 if n <= 8 else 3))) >= 180  # at least 180 px per row of panels


def test_result_n3_m1(tmp_path: Path) -> None:
    folder = make_result(tmp_path / "n3", 3, 1, states=["x", "y", "z"])
    paths = P.plot_result(folder)
    assert [p.name for p in paths] == ["states.png", "sliding.png", "gain.png", "inputs.png"]
    assert all(p.parent == folder / "figures" for p in paths)
    assert_pngs(paths)
    data = P.load_result(folder)
    assert data.states == ["x", "y", "z"] and data.m == 1 and data.ref is None and data.ucmd is None
    assert data.epsilon == 0.3 and data.epsilon_source == "summary.json epsilon"
    figs = P.result_figures(data)
    assert all(len(lines(ax)) == 1 for ax in figs["states"].axes)  # no reference: one line per panel


def test_result_n4_m2_with_reference_and_commanded_input(tmp_path: Path) -> None:
    folder = make_result(tmp_path / "n4", 4, 2, ref=True, ucmd=True)
    data = P.load_result(folder)
    assert data.n == 4 and data.m == 2
    assert data.ref is not None and data.ref.shape == (4000, 4) and data.ucmd is not None
    figs = P.result_figures(data)
    st = figs["states"]
    assert len(st.axes) == 4
    for ax, name in zip(st.axes, data.states):
        labels = [ln.get_label() for ln in lines(ax)]
        assert labels == [name, f"ref_{name}"]
        assert lines(ax)[1].get_linestyle() == "--"
    assert len(figs["sliding"].axes) == 3 * 2  # start, whole run, band zoom per channel
    zoom = figs["sliding"].axes[2]
    assert zoom.get_ylim() == pytest.approx((-0.39, 0.39))
    assert len(figs["inputs"].axes) == 2 * 2
    first = figs["inputs"].axes[0]
    assert [ln.get_label() for ln in lines(first)] == ["ucmd1 (commanded)", "u1 (applied)"]
    assert_pngs(P.plot(folder, tmp_path / "out"))
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [
        "gain.png",
        "inputs.png",
        "sliding.png",
        "states.png",
    ]


def test_header_is_read_by_position(tmp_path: Path) -> None:
    # states named like the other columns are still states
    folder = make_result(tmp_path / "odd", 3, 1, rows=200, states=["u1", "s1", "sigma1"], ref=True, ucmd=True)
    data = P.load_result(folder)
    assert data.states == ["u1", "s1", "sigma1"] and data.m == 1
    assert data.ref is not None and data.ucmd is not None


def test_decimation_keeps_the_envelope_and_is_fast() -> None:
    rng = np.random.default_rng(2)
    y = rng.standard_normal(1_000_000)
    y[123_456] = 50.0
    y[654_321] = -50.0
    y[500_000:500_010] = np.nan
    idx = P.envelope_indices(y, 1000)
    assert len(idx) <= 2002 and np.all(np.diff(idx) > 0)
    assert 123_456 in idx and 654_321 in idx and idx[0] == 0 and idx[-1] == len(y) - 1
    # every bucket's min and max are kept
    per = -(-len(y) // 1000)
    kept = y[idx]
    assert np.nanmax(kept) == 50.0 and np.nanmin(kept) == -50.0
    for b in (0, 17, 999):
        seg = y[b * per : (b + 1) * per]
        sel = kept[(idx >= b * per) & (idx < (b + 1) * per)]
        assert np.nanmax(seg) in sel and np.nanmin(seg) in sel
    short = np.arange(10.0)
    assert np.array_equal(P.envelope_indices(short, 1000), np.arange(10))


def test_failed_run_and_missing_epsilon(tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    logger = logging.getLogger("smcgen.apps.plot")
    logger.addHandler(caplog.handler)  # the CLI's setup stops propagation from "smcgen"
    caplog.set_level(logging.INFO, logger="smcgen.apps.plot")
    folder = make_result(tmp_path / "f", 3, 1, rows=2000, failed_at=1500, summary={"epsilon": "DROP"})
    data = P.load_result(folder)
    assert data.epsilon is None and data.nonfinite == 1 and len(data.t) == 1501
    logger.removeHandler(caplog.handler)
    assert "band not drawn" in caplog.text  # logged, never printed
    figs = P.result_figures(data)
    assert "status failed: state q1 is not finite" in figs["states"].get_suptitle()
    assert "no epsilon band" in figs["sliding"].get_suptitle()
    for name in ("states", "sliding"):  # NaN and a short horizon draw
        assert_png_bytes(render(figs[name]))


def test_no_rows(tmp_path: Path) -> None:
    # a run that failed at sample 0; a sweep without runs
    folder = make_result(tmp_path / "r", 3, 2, rows=100)
    path = folder / "trajectory.csv"
    path.write_text(path.read_text().splitlines()[0] + "\n")
    data = P.load_result(folder)
    assert data.x.shape == (0, 3) and data.m == 2
    figs = P.result_figures(data)
    assert len(figs["states"].axes) == 3 and len(figs["inputs"].axes) == 4
    sweep = tmp_path / "sw"
    sweep.mkdir()
    (sweep / "runs.csv").write_text("run,status,iae\n")
    assert P.plot(sweep) == []


def test_epsilon_from_artifacts_is_checked_against_reach_time(tmp_path: Path) -> None:
    art = tmp_path / "art"
    art.mkdir()
    folder = make_result(tmp_path / "r", 3, 1, rows=500, summary={"epsilon": "DROP", "artifacts": str(art)})
    for eps, expected in ((0.3, 0.3), (2.0, None)):  # 2.0 gives another reach_time: not the run's band
        manifest = {"parameters": [{"name": "epsilon", "value": [eps]}]}
        (art / "manifest.json").write_text(json.dumps(manifest))
        assert P.load_result(folder).epsilon == expected
    summary = json.loads((folder / "summary.json").read_text())
    (folder / "summary.json").write_text(json.dumps({**summary, "epsilon": None}))  # recorded as absent: final
    (art / "manifest.json").write_text(json.dumps({"parameters": [{"name": "epsilon", "value": [0.3]}]}))
    assert P.load_result(folder).epsilon is None


def test_times_from_the_columns_without_summary(tmp_path: Path) -> None:
    folder = make_result(tmp_path / "r", 2, 1, rows=400)
    ref = P.load_result(folder)
    (folder / "summary.json").unlink()
    data = P.load_result(folder)
    assert data.summary == {} and data.epsilon is None
    assert data.switch_time == ref.switch_time
    assert_png_bytes(render(P.gain_figure(data)))


def test_sweep(tmp_path: Path) -> None:
    folder = make_sweep(tmp_path / "sw")
    paths = P.plot(folder)
    # and each metric against each varied input (x0_x, mu): tests/test_sweep_plots.py
    assert [p.name for p in paths] == ["sweep_metrics.png", "sweep_status.png", "sweep_vs_x0_x.png", "sweep_vs_mu.png"]
    assert_pngs(paths)
    data = P.load_sweep(folder)
    fig = P.metrics_figure(data)
    assert fig is not None
    # present, non-empty metrics only, in SWEEP_METRICS order
    assert [ax.get_xlabel() for ax in fig.axes] == ["iae", "ise", "control_energy", "peak_abs_u", "reach_time [s]"]
    assert fig.axes[2].get_xscale() == "log"  # control_energy spans 4 decades
    vals, empty = data.numbers("reach_time")
    assert vals.size + empty == 54  # the ok runs
    status = P.status_figure(data)
    assert status is not None
    assert [t.get_text() for t in status.axes[0].get_yticklabels()] == ["ok", "failed", "refused"]


def test_sweep_without_metrics(tmp_path: Path) -> None:
    folder = tmp_path / "sw"
    folder.mkdir()
    (folder / "runs.csv").write_text("run,status,iae\n0,ok,\n1,failed: x,\n")
    paths = P.plot_sweep(folder)
    assert [p.name for p in paths] == ["sweep_status.png"]


def test_errors(tmp_path: Path) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SpecError, match=r"empty: neither file; expected .*trajectory\.csv.*runs\.csv"):
        P.plot(empty)
    with pytest.raises(SpecError, match="not a folder"):
        P.plot(tmp_path / "missing")
    folder = make_result(tmp_path / "r", 3, 1, rows=100)
    blocker = tmp_path / "file.txt"
    blocker.write_text("")
    with pytest.raises(SmcgenIOError, match=r"cannot write figures to .*file\.txt") as info:
        P.plot(folder, blocker / "figures")
    assert info.value.exit_code == 4 and isinstance(info.value, OSError) and isinstance(info.value, SmcgenError)
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "trajectory.csv").write_text("time,x,u1\n0,1,2\n")
    with pytest.raises(SpecError, match=r"trajectory\.csv: the header starts with"):
        P.plot(bad)


def test_no_heavy_imports_and_no_pyplot(tmp_path: Path) -> None:
    folder = make_result(tmp_path / "r", 2, 1, rows=100)
    code = (
        # the raw rcParams entry: matplotlib.get_backend() would resolve it (and import pyplot)
        "import sys, matplotlib; raw = lambda: dict.__getitem__(matplotlib.rcParams, 'backend'); before = raw(); "
        "import io, smcgen.apps.plot as P; figs = P.result_figures(P.load_result(sys.argv[1])); assert len(figs) == 4; "
        "figs['sliding'].savefig(io.BytesIO(), format='png'); "
        "assert 'matplotlib.pyplot' not in sys.modules; "
        "bad = [m for m in ('sympy', 'casadi', 'control') if m in sys.modules]; assert not bad, bad; "
        "assert raw() == before, (raw(), before)"
    )
    subprocess.run([sys.executable, "-c", code, str(folder)], check=True)


def test_real_result(tmp_path: Path) -> None:
    """`smcgen simulate` on the paper's spec, then plot. A copy of the committed artifacts is passed with
    --artifacts, so that a stale one is regenerated there and never into the repository's generated/."""
    import shutil

    from smcgen.cli import main

    art = tmp_path / "art"
    shutil.copytree(ROOT / "generated" / "plasma_torch", art)
    out = tmp_path / "res"
    spec = str(ROOT / "derivation" / "plasma_torch.toml")
    assert main(["simulate", spec, "--artifacts", str(art), "-o", str(out)]) == 0
    data = P.load_result(out)
    assert data.states == ["x", "y", "z"] and data.m == 1 and len(data.t) == 20000
    assert data.epsilon == 0.3  # summary.json or, checked against reach_time, the artifacts or the spec
    paths = P.plot(out)
    assert_pngs(paths)
    assert len(paths) == 4
