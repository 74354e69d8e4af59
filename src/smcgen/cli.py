"""Command line: ``smcgen generate | verify | simulate | paper | sweep | export`` (CONTRACT.md section 4).

Exit status: 0 done; 1 a verification check failed; 2 invalid spec or usage;
3 the simulation failed numerically (what was computed is still written); 4 an I/O or
environment failure (an output folder or the cache that cannot be written, checked before
any work where it can be), with the path named.
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import os
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

# One BLAS thread per process, unless the user says otherwise, set before NumPy is imported: smcgen's
# matrices are a few states wide, where BLAS threads never help, and on a small machine the idle
# threads of NumPy's and SciPy's two OpenBLAS pools spin beside the compiled loop and the sweep's
# workers (a 2-core sweep ran some 13 % more runs per second with it; docs/benchmarks.md).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from .core._hashing import json_safe
from .core.errors import SmcgenError

BUG_EXIT = 70


def _laws() -> tuple[str, ...]:
    from .laws import LAW_NAMES

    return LAW_NAMES


def _law_help(verb: str) -> str:
    """``--law``'s help: every registered law with its few words, then the default."""
    from .laws import REGISTRY

    laws = "; ".join(f"{name}: {law.short}" for name, law in REGISTRY.items())
    return f"the law to {verb} ({laws}) (default: the spec's controller.law)"


EXIT_STATUS = (
    "exit status: 0 done; 1 a verification or design check failed; 2 invalid spec or usage; "
    "3 the simulation failed numerically (what was computed is written, marked failed); "
    "4 an I/O or environment failure; 70 a bug in smcgen (please file it)"
)
SPEC_HELP = "the plant and controller spec, a TOML file (docs/spec.md; derivation/plasma_torch.toml is the paper's)"

SET_HELP = (
    "a number of the run, KEY=VALUE with VALUE a TOML value (repeatable): a controller key (mu=100, "
    "'F=[[2, 1]]', switching=tanh, reference.G=..., super_twisting.k1=...), a plant parameter (plant.NAME=...), "
    "or a key of the scenario (scenario.dt=1e-4, scenario.x0=[...], scenario.noise.seed=3). Checked by the "
    "spec's rules (exit 2) and the design checks (exit 1 unless --force); P is re-solved from (3) (default: none)"
)


def _parser() -> argparse.ArgumentParser:
    from . import __version__

    p = argparse.ArgumentParser(
        prog="smcgen",
        description="Barrier-function adaptive NTSMC: derive, verify, "
        "generate and simulate controllers for plants in the regular form (1)-(2).",
        epilog=EXIT_STATUS + "; `smcgen COMMAND --help` describes each command",
    )
    p.add_argument("--version", action="version", version=f"smcgen {__version__}", help="print the version and exit")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", help="each has its own --help")

    g = sub.add_parser(
        "generate",
        help="derive, verify and emit the controller of SPEC",
        description="Derive the laws of SPEC, run the design checks and write C code, header and "
        "manifest.json into DIR; the compiled library goes to the cache ($SMCGEN_CACHE, default ~/.cache/smcgen).",
        epilog=EXIT_STATUS,
    )
    g.add_argument("spec", metavar="SPEC", help=SPEC_HELP)
    g.add_argument(
        "-o", dest="out", metavar="DIR", help="artifact folder (default: generated/<name>, <name> the spec's)"
    )
    g.add_argument(
        "--force",
        action="store_true",
        help="emit even if a design assumption, an identity of the derivation or a code check fails "
        "(recorded in the manifest; default: refuse, exit 1)",
    )

    _add_progress(g)

    v = sub.add_parser(
        "verify",
        help="run every check of the derivation on SPEC",
        description="Run every check of the derivation on SPEC: the design assumptions, the identities of "
        "the derivation and the paper's inequalities on samples (docs/verification.md).",
        epilog=EXIT_STATUS,
    )
    v.add_argument("spec", metavar="SPEC", help=SPEC_HELP)
    v.add_argument(
        "--json",
        action="store_true",
        help='print one JSON object {"P", "Q", "checks"} on stdout (default: a table for people)',
    )
    v.add_argument(
        "--artifacts",
        metavar="DIR",
        help="also check the artifacts in DIR (their provenance, compiled library and manifest functions) "
        "against the design (CONTRACT.md 5.6; default: the design's own functions only, in memory)",
    )

    _add_progress(v)

    s = sub.add_parser(
        "simulate",
        help="simulate a scenario of SPEC with the generated controller",
        description="Simulate a scenario of SPEC with the generated controller (CONTRACT.md section 3) and "
        "write OUT/trajectory.csv and OUT/summary.json. Artifacts that are missing or stale are regenerated first.",
        epilog=EXIT_STATUS,
    )
    s.add_argument("spec", metavar="SPEC", help=SPEC_HELP)
    s.add_argument(
        "--scenario", metavar="NAME", help="a [scenario.NAME] of the spec (default: nominal, else the spec's first)"
    )
    s.add_argument("--law", choices=_laws(), help=_law_help("run"))
    s.add_argument(
        "--engine",
        choices=("loop", "fused"),
        default="loop",
        help="loop: the compiled step called once per sample; fused: the horizon in compiled chunks, "
        "the same numbers (default: %(default)s)",
    )
    s.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    s.add_argument(
        "--force",
        action="store_true",
        help="run even if a design check fails with the --set values (recorded; default: refuse, exit 1)",
    )
    s.add_argument(
        "--plot", action="store_true", help="also draw PNG figures into OUT/figures (smcgen plot; default: none)"
    )
    s.add_argument(
        "--require",
        choices=["settled"],
        default=None,
        help="exit 1 unless the run's verdict is this (CONTRACT.md 5.9; default: any verdict exits 0)",
    )
    s.add_argument(
        "--artifacts",
        metavar="DIR",
        help="artifact folder, regenerated there if missing or stale (default: generated/<name>)",
    )
    s.add_argument("-o", dest="out", metavar="OUT", help="result folder (default: results/<name>/<scenario>)")
    s.add_argument(
        "--repeat",
        type=int,
        default=1,
        metavar="N",
        help="run N times in this process (timing) and write the last (default: %(default)s)",
    )
    s.add_argument(
        "--state-bound",
        type=float,
        default=1e8,
        metavar="B",
        help="stop, marked failed (exit 3), when a state leaves [-B, B] (default: 1e8)",
    )
    _add_progress(s)

    pl = sub.add_parser(
        "plot",
        help="PNG figures of a simulate or sweep result folder",
        description="PNG figures of a result folder: states, s and sigma with the band, vhat and mode, "
        "inputs (simulate); distributions of the metrics (sweep). docs/plots.md",
        epilog=EXIT_STATUS,
    )
    pl.add_argument("result", metavar="RESULT_DIR", help="a folder written by smcgen simulate or smcgen sweep")
    pl.add_argument("-o", dest="out", metavar="DIR", help="where the PNGs go (default: RESULT_DIR/figures)")

    pa = sub.add_parser(
        "paper",
        help="reproduce the paper's section 4",
        description="Reproduce the paper's section 4 (figures, tables, audit, claims) from the packaged paper "
        "spec; never writes the repository.",
        epilog=EXIT_STATUS,
    )
    pa.add_argument(
        "-o", dest="out", metavar="OUT", default="results/paper", help="result folder (default: %(default)s)"
    )
    _add_sweep_export(sub)
    _add_tune(sub)
    return p


def _add_tune(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """``smcgen tune`` (CONTRACT.md 5.6; docs/tune.md)."""
    tu = sub.add_parser(
        "tune",
        help="choose gains by optimisation through the generated closed loop",
        description="Tune numbers of the design (gains, F, ...) for an objective of the run metrics, averaged over "
        "the scenarios and Monte Carlo draws; every candidate passes the spec's rules and the design checks. Writes "
        "OUT/tuned.toml, OUT/tune.json, OUT/convergence.png and a held-out evaluation (docs/tune.md).",
        epilog=EXIT_STATUS,
    )
    tu.add_argument("spec", metavar="SPEC", help=SPEC_HELP)
    tu.add_argument(
        "--vary",
        action="append",
        required=True,
        metavar="NAME[=LO:HI][,NAME[=LO:HI]...]",
        help="the numbers to tune by their spec keys (mu, Gamma, epsilon, F, gamma, ...), with optional bounds "
        "per entry (repeatable; required, no default; unbounded: the spec's value /100 to *100)",
    )
    tu.add_argument(
        "--objective",
        metavar="EXPR",
        help="an expression of the metrics (iae, ise, control_energy, control_total_variation or tv, peak_abs_u, "
        "final_error, reach_time, switch_time, guard_events, guard_episodes) and their baselines NAME_0 on the same "
        "draw (default: iae / iae_0 + control_total_variation / tv_0)",
    )
    tu.add_argument(
        "--scenario",
        action="append",
        metavar="NAME",
        help="a scenario to average over (repeatable; default: nominal, else the spec's first)",
    )
    tu.add_argument(
        "--samples",
        type=int,
        metavar="N",
        help="Monte Carlo draws per scenario, drawn as below with seed 0; N held-out draws with seed N "
        "(default: none, the nominal runs only)",
    )
    tu.add_argument(
        "--x0-spread",
        type=float,
        default=0.0,
        metavar="D",
        help="draws: x0 = scenario x0 + U(-D, D) per state (default: 0.0, the scenario's x0)",
    )
    tu.add_argument(
        "--amplitude", metavar="LO:HI", help="draws: disturbance amplitude factor, uniform (default: 1, as written)"
    )
    tu.add_argument(
        "--frequency", metavar="LO:HI", help="draws: disturbance frequency factor, uniform (default: 1, as written)"
    )
    tu.add_argument(
        "--noise-seeds",
        action="store_true",
        help="draws: draw i gets noise seed i (held-out: N + i) (default: the scenario's seed)",
    )
    tu.add_argument(
        "--true-plant",
        action="append",
        metavar="NAME=LO:HI[,...]",
        help="draws: the simulated plant's parameter NAME uniform in [LO, HI], the controller keeping the spec's "
        "(CONTRACT.md 5.8; robust tuning; needs --samples) (default: the plant is the model)",
    )
    tu.add_argument(
        "--worst-case",
        action="store_true",
        help="the objective is the worst draw's, not the mean over the draws (default: the mean)",
    )
    tu.add_argument(
        "--method",
        choices=("gradient", "derivative-free"),
        default="derivative-free",
        help="derivative-free: CMA-ES over parallel sweeps (any switching, any objective); gradient: IPOPT with "
        "CasADi's derivative of the horizon (sgn tuned as tanh, boundary layer epsilon/2) "
        "(default: derivative-free)",
    )
    tu.add_argument(
        "--max-evaluations",
        type=int,
        metavar="N",
        help="budget: objective evaluations (derivative-free) or IPOPT iterations (gradient) "
        "(default: 100 per tuned coordinate, at least 100; gradient 60)",
    )
    tu.add_argument(
        "--workers", type=int, metavar="N", help="processes for the simulations (default: all cores; 1: this process)"
    )
    tu.add_argument(
        "--artifacts",
        metavar="DIR",
        help="artifact folder, used if current (default: generated/<name> if current, else the cache)",
    )
    tu.add_argument("--no-progress", action="store_true", help="no progress bar (default: a bar on stderr)")
    tu.add_argument(
        "-o",
        dest="out",
        metavar="OUT",
        required=True,
        help="result folder: tuned.toml, tune.json, convergence.png (required, no default)",
    )


def _add_sweep_export(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sw = sub.add_parser(
        "sweep",
        help="many simulations (batch or Monte Carlo), summary metrics per run",
        description="Many simulations of one scenario, from a runs file (--runs) or drawn (--samples), "
        "on all local cores; writes the summary metrics per run (docs/engines.md). Give --runs or --samples.",
        epilog=EXIT_STATUS,
    )
    sw.add_argument("spec", metavar="SPEC", help=SPEC_HELP)
    sw.add_argument(
        "--scenario",
        metavar="NAME",
        help="the scenario every run starts from (default: nominal, else the spec's first)",
    )
    sw.add_argument("--law", choices=_laws(), help=_law_help("run"))
    sw.add_argument(
        "--engine", choices=("loop", "fused"), default="fused", help="as for simulate (default: %(default)s)"
    )
    sw.add_argument(
        "--artifacts",
        metavar="DIR",
        help="artifact folder, used if current (default: generated/<name> if current, else the cache)",
    )
    sw.add_argument("-o", dest="out", metavar="OUT", help="result folder (default: results/<name>/sweep_<scenario>)")
    sw.add_argument(
        "--plot",
        action="store_true",
        help="also draw PNG figures into OUT/figures: histograms, statuses, each metric against each varied "
        "variable by verdict (smcgen plot; default: none)",
    )
    sw.add_argument(
        "--runs",
        metavar="FILE",
        help="JSON list of runs (keys: x0, overrides, disturbance_amplitude, "
        "disturbance_frequency, noise_seed, scenario, law) (default: none, give --samples)",
    )
    sw.add_argument(
        "--samples",
        type=int,
        metavar="N",
        help="Monte Carlo: N runs drawn uniformly as below (default: none, give --runs)",
    )
    sw.add_argument("--seed", type=int, default=0, metavar="S", help="Monte Carlo seed (default: %(default)s)")
    sw.add_argument(
        "--x0-spread",
        type=float,
        default=0.0,
        metavar="D",
        help="x0 = scenario x0 + U(-D, D) per state (default: %(default)s, the scenario's x0)",
    )
    sw.add_argument(
        "--amplitude", metavar="LO:HI", help="disturbance amplitude factor, uniform (default: 1, as written)"
    )
    sw.add_argument(
        "--frequency", metavar="LO:HI", help="disturbance frequency factor, uniform (default: 1, as written)"
    )
    sw.add_argument(
        "--vary",
        action="append",
        default=[],
        metavar="NAME=LO:HI",
        help="a scalar parameter (a key of --set), uniform; repeatable (default: none)",
    )
    sw.add_argument(
        "--noise-seeds",
        action="store_true",
        help="run i gets noise seed S + i (default: the scenario's seed for every run)",
    )
    sw.add_argument("--workers", type=int, metavar="N", help="processes (default: all cores; 1: this process)")
    sw.add_argument("--no-progress", action="store_true", help="no progress bar on stderr (default: shown)")

    an = sub.add_parser(
        "analyze",
        help="sliding-mode poles, the closed loop linearised, the Bode plot of the equivalent loop",
        description="What a control engineer looks at first: the sliding-mode poles eig(A11 - A12 F), the "
        "sampled closed loop linearised at the origin through python-control, and the Bode plot of the "
        "equivalent loop s -> x1 (OUT/analyze.md, analyze.json, bode.png).",
        epilog=EXIT_STATUS,
    )
    an.add_argument("spec", metavar="SPEC", help=SPEC_HELP)
    an.add_argument("-o", dest="out", metavar="DIR", help="output folder (default: results/<name>/analyze)")
    an.add_argument("--law", choices=_laws(), help=_law_help("analyze"))
    an.add_argument("--scenario", metavar="NAME", help="scenario (default: nominal, else the spec's first)")
    an.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)

    ex = sub.add_parser(
        "export",
        help="the controller alone as standalone C (header, source, example main)",
        description="The controller alone as standalone C: header, source and an example main, with its "
        "default parameters packed through the gate (--set re-solves P).",
        epilog=EXIT_STATUS,
    )
    ex.add_argument("spec", metavar="SPEC", help=SPEC_HELP)
    ex.add_argument("-o", dest="out", metavar="DIR", help="output folder (default: results/<name>/export_<law>)")
    ex.add_argument("--law", choices=_laws(), help=_law_help("export"))
    ex.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=SET_HELP)
    ex.add_argument(
        "--force",
        action="store_true",
        help="export even if a design check fails with the --set values (default: refuse, exit 1)",
    )
    ex.add_argument(
        "--scenario",
        metavar="NAME",
        help="whose dt (and x0, for a default x1_ref) to use (default: nominal, else the spec's first)",
    )
    ex.add_argument(
        "--precision",
        choices=["double", "single"],
        default="double",
        help="the controller's reals: double, or float with f constants and the float math functions "
        "(then also run in closed loop on the host against simulate; default: double)",
    )
    ex.add_argument(
        "--target",
        choices=["host", "cortex-m4"],
        default="host",
        help="cortex-m4: cross-compile for a Cortex-M4F (arm-none-eabi-gcc, newlib), run the self-test on an "
        "emulated MPS2-AN386 (qemu-system-arm) and record flash, RAM, stack and per-step cost (default: host)",
    )
    ex.add_argument(
        "--fmu",
        action="store_true",
        help="also write FMI 2.0 co-simulation FMUs: DIR/<name>_<law>.fmu (the controller) and "
        "DIR/<name>_<law>_closed_loop.fmu (plant and controller) (default: no FMU)",
    )
    ex.add_argument(
        "--x1-ref",
        dest="x1_ref",
        choices=["scenario", "latch"],
        default="scenario",
        help="where the spec leaves x1_ref out: scenario = the x1 part of the scenario's x0, latch = the x1 part of "
        "the first measurement (the export then depends on no scenario's x0) (default: scenario)",
    )
    ex.add_argument(
        "--artifacts",
        metavar="DIR",
        help="artifact folder, used if current (default: generated/<name> if current, else the cache)",
    )


def _writable(*outs: str | Path | None, cache: bool = True) -> None:
    """Before any work: each output folder can be written, and the cache (exit 2 or 4, the path named)."""
    from .artifacts.files import check_cache_dir, check_output_dir

    for out in outs:
        if out is not None:
            check_output_dir(out)
    if cache:
        check_cache_dir()


def _own_artifact_folder(spec_path: str, folder: str | Path | None, what: str) -> None:
    """Refuse, before any work, to replace an artifact folder of another plant (or of other files, or a link).

    The same rule as the writer's (:func:`smcgen.artifacts.writer.owner_problem`), which every path that writes
    artifacts applies again; here it names the option and comes before the derivation.
    """
    if folder is None:
        return
    from .artifacts.writer import owner_problem
    from .core._toml import read_toml

    try:
        name = read_toml(spec_path).get("name")
    except SmcgenError:
        return  # the spec's own error comes next, as for every command
    if not isinstance(name, str):
        return
    problem = owner_problem(folder, name)
    if problem is not None:
        raise _usage(f"{what} {problem}")


def _cmd_generate(a: argparse.Namespace) -> int:
    from .build.pipeline import generate

    _writable(a.out)
    _own_artifact_folder(a.spec, a.out, "-o")
    from .build.pipeline import claim_folder, record_source

    _, h = claim_folder(a.spec, a.out)
    folder = generate(a.spec, a.out, force=a.force)
    if h is not None:  # written now: the folder records its spec file (a no-op generation writes nothing)
        record_source(folder, a.spec, h)
    print(f"artifacts: {folder}")
    return 0


def _cmd_verify(a: argparse.Namespace) -> int:
    from .build.provenance import verify_all
    from .core.progress import task
    from .derivation.design import derive
    from .model.spec import load_spec
    from .verify import format_table

    spec = load_spec(a.spec)
    with task(f"verifying {spec.name}", 2) as step:  # on stderr, where asked; stdout keeps the table or the JSON
        step("deriving")
        design = derive(spec)
        if a.artifacts is not None and not Path(a.artifacts).is_dir():
            raise _usage(f"--artifacts: expected an artifact folder, found no folder {a.artifacts}")
        step("checks" + (f" and the artifacts in {a.artifacts}" if a.artifacts else ""))
        checks = verify_all(design, a.artifacts)
    ok = all(c.passed for c in checks)
    if a.json:  # exactly the object of CONTRACT.md section 4 (extra keys inside each check)
        obj = {"P": design.lyap.P.tolist(), "Q": design.lyap.Q.tolist(), "checks": [c.as_dict() for c in checks]}
        print(json.dumps(json_safe(obj), indent=1, allow_nan=False))  # NaN/Inf (a singular (3)) as null
    else:
        print(format_table(checks, law=design.spec.controller.law))
    return 0 if ok else 1


def _checked_overrides(spec_path: str, items: list[str], scenario: str | None) -> dict[str, Any]:
    """``--set`` items, their keys checked against the spec's content before anything is generated.

    One validation of the numbers, the gate's (:mod:`smcgen.runtime.gate`: the spec's rules, then the design
    checks with the new numbers), which :func:`~smcgen.engines.simulator.simulate` runs; here only what needs
    no artifacts: an unknown, structural or doubly given key is refused before a regeneration (exit 2). No
    SymPy: a spec that does not parse is reported by the generation that follows, with its own message.
    """
    from .core._toml import read_toml
    from .runtime.gate import apply_overrides, parse_set

    overrides = parse_set(items)
    if not overrides:
        return overrides
    raw = read_toml(spec_path)
    scenarios = raw.get("scenario")
    if isinstance(raw.get("plant"), dict) and isinstance(raw.get("controller"), dict) and isinstance(scenarios, dict):
        name = scenario or ("nominal" if "nominal" in scenarios else next(iter(scenarios), None))
        if name is not None and isinstance(scenarios.get(name), dict):
            apply_overrides(raw, overrides, name)
    return overrides


def _cmd_simulate(a: argparse.Namespace) -> int:
    from .build.pipeline import ensure_artifacts
    from .engines.simulator import simulate, write_results

    if a.repeat < 1:
        raise _usage("--repeat: expected a positive integer")
    if not a.state_bound > 0 or a.state_bound == float("inf"):
        raise _usage(f"--state-bound: expected a positive finite number, found {a.state_bound}")
    if a.out and Path(a.out).exists() and not Path(a.out).is_dir():
        raise _usage(f"-o: expected a folder for the results, found the file {a.out}")
    _writable(a.out)
    overrides = _checked_overrides(a.spec, a.set, a.scenario)
    _own_artifact_folder(a.spec, a.artifacts, "--artifacts")
    art = ensure_artifacts(a.spec, a.artifacts)
    if not a.out:  # the default folder, checked before the run too
        _writable(Path("results") / art.name / art.scenario(a.scenario)["name"], cache=False)
    res = simulate(
        art,
        a.scenario,
        a.law,
        overrides=overrides,
        engine=a.engine,
        repeat=a.repeat,
        state_bound=a.state_bound,
        force=a.force,
    )
    out = Path(a.out) if a.out else Path("results") / art.name / res.scenario
    from .core.rules import plant_units

    units = plant_units(art.manifest["spec"]["plant"]) or {}  # [plant] units: summary.json and the printout
    extra: dict[str, Any] = {"spec": str(a.spec), "artifacts": str(art.folder)}
    if units:
        extra["units"] = units
    write_results(res, out, extra=extra)
    s = res.summary()
    print(
        f"{art.name} / {res.scenario}: law {res.law}, engine {res.engine} ({res.backend}), "
        f"{s['steps']} samples of dt = {res.dt:g}"
    )
    print(
        f"  status {res.status}; reach_time {_quantity(s['reach_time'], 's')}, "
        f"switch_time {_quantity(s['switch_time'], 's')}, guard_events {s['guard_events']}"
    )
    # a tracking run: the error x_N - x_r(t_N) is what says how well it tracked (CONTRACT.md 5.2)
    label, final = ("final error", s["final_error"]) if res.x_ref is not None else ("final state", s["final_state"])
    fs = ", ".join(
        f"{n} = {_quantity(v, units.get(n, ''), none='nan')}" for n, v in zip(res.states, final, strict=False)
    )
    print(f"  {label} {fs}; wall {res.wall_s_per_run * 1e3:.1f} ms per run")
    print(f"  verdict {s['verdict']}: {s['verdict_reason']}")
    print(f"results: {out}")
    if a.plot:
        from .apps.plot import plot_result

        figures = plot_result(out)
        print(f"figures: {figures[0].parent if figures else out} ({len(figures)} PNG)")
    if not res.ok:
        print(
            f"smcgen: error: the simulation {res.status}; what was computed up to there is in {out}, marked failed",
            file=sys.stderr,
        )
        return 3
    if a.require is not None and s["verdict"] != a.require:
        why = f"the verdict is {s['verdict']!r} ({s['verdict_reason']})"
        print(f"smcgen: --require {a.require}: {why}", file=sys.stderr)
        return 1
    return 0


def _quantity(v: Any, unit: str = "", none: str | None = None) -> str:
    """A printed number to the digits that carry meaning (4 significant: 0.2171, not 0.21710000000000002).

    None prints as ``none`` (``nan`` without a unit, or ``none`` given)."""
    if v is None:
        return none if none is not None else "none" if unit else "nan"
    text = f"{float(v):.4g}"
    return f"{text} {unit}" if unit else text


def _cmd_sweep(a: argparse.Namespace) -> int:
    from .apps.sweep import run_cli

    _writable(a.out)
    return run_cli(a)


def _cmd_analyze(a: argparse.Namespace) -> int:
    from .apps.analyze import analyze
    from .build.pipeline import resolve_artifacts

    _writable(a.out)
    overrides = _checked_overrides(a.spec, a.set, a.scenario)
    art = resolve_artifacts(a.spec)
    out = Path(a.out) if a.out else Path("results") / art.name / "analyze"
    rep = analyze(art, out, a.law, a.scenario, overrides)
    poles = ", ".join(f"{p['re']:.4g}{p['im']:+.4g}j" for p in rep["sliding_mode_poles"])
    loop = rep["closed_loop_linearisation"]
    print(f"{art.name} / {rep['scenario']}: law {rep['law']}")
    print(f"  sliding-mode poles eig(A11 - A12 F): {poles}")
    marg = f", marginal in {', '.join(loop['marginal_states'])}" if loop["marginal_states"] else ""
    print(f"  sampled closed loop at the origin: spectral radius {loop['spectral_radius']:.4g} "
          f"({'stable' if loop['stable'] else 'NOT stable'}{marg})")  # fmt: skip
    print(f"results: {out}")
    return 0


def _cmd_export(a: argparse.Namespace) -> int:
    from .apps.export import run_cli

    _writable(a.out)
    return run_cli(a)


def _cmd_tune(a: argparse.Namespace) -> int:
    from .apps.tune import run_cli

    _writable(a.out)
    return run_cli(a)


def _cmd_plot(a: argparse.Namespace) -> int:
    from .apps.plot import plot

    _writable(a.out or Path(a.result) / "figures", cache=False)
    figures = plot(a.result, a.out)
    for f in figures:
        print(f"figure: {f}")
    return 0


def _cmd_paper(a: argparse.Namespace) -> int:
    from .apps.paper import run_paper

    _writable(a.out)
    run_paper(Path(a.out))
    return 0


class _Usage(SmcgenError):
    exit_code = 2


def _usage(msg: str) -> _Usage:
    return _Usage(msg)


def _show_warning(  # noqa: PLR0913  the signature of warnings.showwarning, which it replaces
    message: Warning | str, category: type[Warning], filename: str, lineno: int, file: Any = None, line: Any = None
) -> None:
    """Warnings as one line ``smcgen: warning: ...`` on stderr (no source line)."""
    print(f"smcgen: warning: {message}", file=sys.stderr)


class _StderrHandler(logging.Handler):
    """Log records as ``smcgen: message`` on the *current* ``sys.stderr`` (which a caller may redirect)."""

    def emit(self, record: logging.LogRecord) -> None:
        print(f"smcgen: {record.getMessage()}", file=sys.stderr)


def _add_progress(p: argparse.ArgumentParser) -> None:
    """``--progress`` / ``--no-progress`` of the commands that may derive and compile (smcgen.core.progress)."""
    grp = p.add_mutually_exclusive_group()
    grp.add_argument(
        "--progress",
        dest="progress",
        action="store_const",
        const=True,
        help="show progress on stderr while deriving, checking and compiling, also where stderr is not a terminal "
        "(default: shown where stderr is a terminal)",
    )
    grp.add_argument(
        "--no-progress",
        dest="progress",
        action="store_const",
        const=False,
        help="never show progress (default: shown where stderr is a terminal)",
    )


def _configure_progress(args: argparse.Namespace) -> None:
    """Progress bars on stderr (smcgen.core.progress): as asked, else where stderr is a terminal; never on stdout."""
    from .core import progress

    want = getattr(args, "progress", None)
    if getattr(args, "no_progress", False):  # sweep and tune: their own bars, and no progress where asked
        want = False
    if want is None:
        try:
            want = sys.stderr.isatty()
        except (AttributeError, ValueError):
            want = False
    progress.configure(bool(want))


def _setup_output() -> None:
    """The library logs to the ``smcgen`` logger and warns through :mod:`warnings`; the CLI shows both on stderr."""
    logger = logging.getLogger("smcgen")
    if not any(isinstance(h, _StderrHandler) for h in logger.handlers):
        logger.addHandler(_StderrHandler())
    logger.setLevel(logging.INFO)
    logger.propagate = False
    warnings.showwarning = _show_warning


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised in the main thread: every ``finally`` runs (a compiler's process group is killed,
    a temporary file removed) before the command ends with exit 143 (issue 27, causes 5 and 11)."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated


def _handle_sigterm() -> Any:
    """Install the SIGTERM handler where this is the main thread (the CLI); the previous one, or ``None``."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return None
    return signal.signal(signal.SIGTERM, _on_sigterm)


@functools.cache
def _cached_parser() -> argparse.ArgumentParser:
    """:func:`_parser`, built once per process: building it costs 3 ms (argparse and gettext), which a caller of
    :func:`main` in one process pays per call (the test suite's bad-input catalogue: some 700 calls)."""
    return _parser()


def main(argv: Sequence[str] | None = None) -> int:
    args = _cached_parser().parse_args(argv)
    for key, value in vars(args).items():  # the parser's list defaults (--set's []) are never shared by two runs
        if isinstance(value, list):
            setattr(args, key, list(value))
    _setup_output()
    _configure_progress(args)
    previous = _handle_sigterm()
    try:
        return _dispatch(args)
    finally:
        if previous is not None:
            import signal

            signal.signal(signal.SIGTERM, previous)


def _dispatch(args: argparse.Namespace) -> int:  # noqa: PLR0911  one except clause and exit code per failure
    try:
        return {
            "generate": _cmd_generate,
            "verify": _cmd_verify,
            "simulate": _cmd_simulate,
            "paper": _cmd_paper,
            "plot": _cmd_plot,
            "sweep": _cmd_sweep,
            "export": _cmd_export,
            "analyze": _cmd_analyze,
            "tune": _cmd_tune,
        }[args.command](args)
    except SmcgenError as exc:
        print(f"smcgen: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except BrokenPipeError:  # the reader went away (smcgen verify SPEC | head): not an error of ours
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 0
    except Terminated:
        print("smcgen: terminated (SIGTERM); nothing half-written was left", file=sys.stderr)
        return 143
    except KeyboardInterrupt:
        print("smcgen: interrupted", file=sys.stderr)
        return 130
    except MemoryError:  # the machine's or a ulimit's limit: an environment failure, not a bug (issue 27)
        print(
            "smcgen: error: out of memory (the machine's or a `ulimit -v` limit); shorten the horizon or lower "
            "$SMCGEN_MAX_MEMORY so that a run is refused before it starts",
            file=sys.stderr,
        )
        return 4
    except OSError as exc:  # an I/O or environment failure not turned into SmcgenIOError where it happened
        where = f" {exc.filename}" if exc.filename else ""
        print(f"smcgen: error: I/O error{where}: {exc.strerror or exc}", file=sys.stderr)
        return 4
    except Exception as exc:
        print(
            f"smcgen: internal error ({type(exc).__name__}: {exc}). This is a bug in smcgen; "
            "please file it with the spec and the command.",
            file=sys.stderr,
        )
        return BUG_EXIT
