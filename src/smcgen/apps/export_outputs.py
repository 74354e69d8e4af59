"""What ``smcgen export`` builds beyond the C files: the single-precision closed loop on the host, the
Cortex-M4F self-test and the FMUs (CONTRACT.md 5.12).  Everything is built in a temporary folder;
the caller writes the returned files only when all of it succeeded."""

from __future__ import annotations

import shutil
import tempfile
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from smcgen import SmcgenIOError, SmcgenWarning

from .export_targets import Exported

__all__ = ["derived_outputs", "replay"]


def replay(art: Any, rv: Any, latch: tuple[int, int] | None) -> Any:
    """``simulate``'s run of the exported numbers (with a latched x1_ref: the value the controller latches)."""
    from smcgen import simulate

    from .export_targets import measurement_noise

    ov = dict(rv.overrides)
    sim = simulate(art, rv.scenario.name, rv.law, overrides=ov or None, force=bool(rv.forced))
    if latch is not None:
        off, size = latch
        NZ = measurement_noise(art.n, rv.scenario)
        e1 = sim.x[0, :size] + NZ[0, :size] - (0 if sim.x_ref is None else sim.x_ref[0, :size])
        if not np.array_equal(e1, rv.p[off : off + size]):
            ov["x1_ref"] = e1.tolist()
            sim = simulate(art, rv.scenario.name, rv.law, overrides=ov, force=bool(rv.forced))
    return sim


def derived_outputs(
    ex: Exported, *, precision: str, target: str, fmu: bool, out_dir: Path | None = None
) -> tuple[dict[str, bytes], dict[str, Any]]:
    """(files to add to the export, entries to add to export.json)."""
    from smcgen import disturbance_grid

    from .export_targets import (
        SELFTEST_SAMPLES,
        check_single,
        compiler_argv,
        cortex_m4,
        host_closed_loop,
        measurement_noise,
    )

    art, rv, P, files, p, latch = ex.art, ex.rv, ex.P, ex.files, ex.p, ex.latch
    sc = rv.scenario
    N, dt = int(sc.steps), float(sc.dt)
    sim = replay(art, rv, latch)
    if sim.status != "ok":
        raise SmcgenIOError(f"export: simulate's run of scenario {sc.name!r} failed ({sim.status}); nothing to replay")
    NZ = measurement_noise(art.n, sc)
    added: dict[str, bytes] = {}
    record: dict[str, Any] = {}
    with tempfile.TemporaryDirectory(prefix="smcgen-export-build-") as tmp:
        work = Path(tmp)
        if precision == "single":
            if shutil.which(compiler_argv()[0]) is None:
                raise SmcgenIOError(
                    f"--precision single: the closed-loop check on the host needs a C compiler ({compiler_argv()[0]!r}"
                    " not found; set $CC or install gcc)"
                )
            fname = art.scenario(sc.name)["function"]
            W = disturbance_grid(art).grid(fname, N, dt, substeps=int(sc.plant_substeps), theta=rv.theta)
            (work / "host").mkdir()
            X2, U2 = host_closed_loop(files, P, art.manifest, int(sc.plant_substeps), np.asarray(W), NZ,
                                      np.asarray(sc.x0, float), p, dt, rv.tracks, work / "host", p_true=rv.p_true,
                                      delay=int(sc.delay), actuator_tau=sc.actuator_tau)  # fmt: skip
            X1 = np.vstack([sim.x, sim.x_final])
            XR = None if sim.x_ref is None else np.vstack([sim.x_ref, sim.x_ref_final])
            record["single_precision_check"] = {
                "scenario": sc.name,
                "what": "the exported single-precision controller in closed loop with the plant in double on the "
                "host (closed_loop_main.c), against smcgen simulate (double)",
                **check_single(X1, X2, sim.u, U2, XR, dt),
            }
            chk = record["single_precision_check"]
            if not chk["same_verdict"]:
                warnings.warn(
                    f"--precision single: the closed loop of scenario {sc.name!r} is "
                    f"{'settled' if chk['single']['settled'] else 'not settled'} in single precision but "
                    f"{'settled' if chk['double']['settled'] else 'not settled'} in double "
                    f"(max state deviation {chk['max_abs_state_deviation']:.3g}; export.json, single_precision_check)",
                    SmcgenWarning,
                    stacklevel=2,
                )
        if target == "cortex-m4":
            ns = min(SELFTEST_SAMPLES, len(sim.x))
            y = sim.x[:ns] + NZ[:ns]
            t = sim.t[:ns] if rv.tracks else None
            (work / "m4").mkdir()
            files_m4, rec = cortex_m4(files, P, precision, y, sim.u[:ns], t, work / "m4", out_dir)
            added.update(files_m4)
            record["targets"] = {"cortex-m4": rec}
        if fmu:
            from .export_fmu import build_fmus

            (work / "fmu").mkdir()
            files_fmu, rec = build_fmus(ex, work / "fmu")
            added.update(files_fmu)
            record["fmu"] = rec
    return added, record
