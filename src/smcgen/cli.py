"""Command line: ``smcgen generate | verify | simulate | paper`` (CONTRACT.md section 4).

Exit status: 0 done; 1 a verification check failed; 2 invalid spec or usage;
3 the simulation failed numerically (what was computed is still written).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from .errors import SmcgenError

LAWS = ("fixed", "adaptive", "barrier", "reference")
BUG_EXIT = 70


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="smcgen", description="Barrier-function adaptive NTSMC: derive, verify, "
                                "generate and simulate controllers for plants in the regular form (1)-(2).")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    g = sub.add_parser("generate", help="derive, verify and emit the controller of SPEC")
    g.add_argument("spec", metavar="SPEC")
    g.add_argument("-o", dest="out", metavar="DIR", help="artifact folder (default generated/<name>)")
    g.add_argument("--force", action="store_true", help="emit even if a design assumption fails (recorded)")

    v = sub.add_parser("verify", help="run every check of the derivation on SPEC")
    v.add_argument("spec", metavar="SPEC")
    v.add_argument("--json", action="store_true", help="print one JSON object")

    s = sub.add_parser("simulate", help="simulate a scenario of SPEC with the generated controller")
    s.add_argument("spec", metavar="SPEC")
    s.add_argument("--scenario", metavar="NAME")
    s.add_argument("--law", choices=LAWS)
    s.add_argument("--engine", choices=("loop", "fused"), default="loop")
    s.add_argument("--artifacts", metavar="DIR", help="artifact folder (default generated/<name>)")
    s.add_argument("-o", dest="out", metavar="OUT", help="result folder (default results/<name>/<scenario>)")
    s.add_argument("--repeat", type=int, default=1, metavar="N", help="run N times (timing); write the last")

    pa = sub.add_parser("paper", help="reproduce the paper's section 4")
    pa.add_argument("-o", dest="out", metavar="OUT", default="results/paper")
    return p


def _cmd_generate(a: argparse.Namespace) -> int:
    from .pipeline import generate  # noqa: PLC0415

    folder = generate(a.spec, a.out, force=a.force)
    print(f"artifacts: {folder}")
    return 0


def _cmd_verify(a: argparse.Namespace) -> int:
    from .design import derive  # noqa: PLC0415
    from .spec import load_spec  # noqa: PLC0415
    from .verify import run_checks  # noqa: PLC0415

    design = derive(load_spec(a.spec))
    checks = run_checks(design)
    ok = all(c.passed for c in checks)
    if a.json:
        print(json.dumps({"P": design.lyap.P.tolist(), "Q": design.lyap.Q.tolist(),
                          "passed": ok, "checks": [c.as_dict() for c in checks]}, indent=1))
    else:
        width = max(len(c.name) for c in checks)
        for c in checks:
            print(f"{'PASS' if c.passed else 'FAIL'}  {c.name:<{width}}  {c.equation:<14} {c.detail}")
        print(f"{sum(c.passed for c in checks)} passed, {sum(not c.passed for c in checks)} failed")
    return 0 if ok else 1


def _cmd_simulate(a: argparse.Namespace) -> int:
    from .pipeline import ensure_artifacts  # noqa: PLC0415
    from .simulate import simulate, write_results  # noqa: PLC0415

    if a.repeat < 1:
        raise _usage("--repeat: expected a positive integer")
    art = ensure_artifacts(a.spec, a.artifacts)
    res = simulate(art, a.scenario, a.law, engine=a.engine, repeat=a.repeat)
    out = Path(a.out) if a.out else Path("results") / art.name / res.scenario
    write_results(res, out, extra={"spec": str(a.spec), "artifacts": str(art.folder)})
    s = res.summary()
    print(f"{art.name} / {res.scenario}: law {res.law}, engine {res.engine} ({res.backend}), "
          f"{s['steps']} samples of dt = {res.dt:g}")
    print(f"  status {res.status}; reach_time {s['reach_time']}, switch_time {s['switch_time']}, "
          f"guard_events {s['guard_events']}")
    fs = ", ".join(f"{n} = {v:.3g}" if v is not None else f"{n} = nan" for n, v in zip(res.states, s["final_state"]))
    print(f"  final state {fs}; wall {res.wall_s_per_run * 1e3:.1f} ms per run")
    print(f"results: {out}")
    return 0 if res.ok else 3


def _cmd_paper(a: argparse.Namespace) -> int:
    from .paper import run_paper  # noqa: PLC0415

    run_paper(Path(a.out))
    return 0


class _Usage(SmcgenError):
    exit_code = 2


def _usage(msg: str) -> _Usage:
    return _Usage(msg)


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return {"generate": _cmd_generate, "verify": _cmd_verify, "simulate": _cmd_simulate,
                "paper": _cmd_paper}[args.command](args)
    except SmcgenError as exc:
        print(f"smcgen: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("smcgen: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - reported as a bug, not a traceback
        print(f"smcgen: internal error ({type(exc).__name__}: {exc}). This is a bug in smcgen; "
              "please file it with the spec and the command.", file=sys.stderr)
        return BUG_EXIT
