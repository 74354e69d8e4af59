"""``smcgen tune SPEC --vary ... -o OUT``: the command line (the only place here that prints)."""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from smcgen import SmcgenIOError, SpecError
from smcgen.apps.sweep import split_interval

from .core import TuneResult, tune
from .objective import parse_objective
from .problem import Problem
from .report import write_tune
from .variables import parse_vary

log = logging.getLogger(__package__)


def _cli_interval(text: str | None, what: str) -> tuple[float, float] | None:
    if text is None:
        return None
    lo, hi = split_interval(text, what)
    if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
        raise SpecError(f"{what}: expected finite LO <= HI, found {text!r}")
    return lo, hi


def _checked_args(a: Any) -> None:
    """The numbers of the command line that argparse cannot check (before anything is read)."""
    if a.samples is not None and a.samples < 1:
        raise SpecError(f"--samples: expected a positive integer, found {a.samples}")
    if a.x0_spread < 0 or not math.isfinite(a.x0_spread):
        raise SpecError(f"--x0-spread: expected a finite number >= 0, found {a.x0_spread}")
    if a.max_evaluations is not None and a.max_evaluations < 1:
        raise SpecError(f"--max-evaluations: expected a positive integer, found {a.max_evaluations}")


def _true_plant_arg(items: Sequence[str] | None) -> dict[str, tuple[float, float]]:
    """``--true-plant NAME=LO:HI[,NAME=LO:HI...]`` (given once or several times) -> {name: (lo, hi)}."""
    true_plant: dict[str, tuple[float, float]] = {}
    for item in items or []:
        for part in item.split(","):
            name, sep, rng = part.partition("=")
            iv = _cli_interval(rng, f"--true-plant {name.strip()}") if sep else None
            if iv is None or not name.strip():
                raise SpecError(f"--true-plant: expected NAME=LO:HI (a plant parameter's range), found {part!r}")
            true_plant[name.strip()] = iv
    return true_plant


def run_cli(a: Any) -> int:
    """``smcgen tune SPEC --vary ... -o OUT`` (see ``smcgen tune --help`` and docs/tune.md)."""
    from smcgen import resolve_artifacts

    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise SpecError(f"-o: expected a folder for the results, found the file {out}")
    vary = parse_vary(a.vary)
    _checked_args(a)
    amplitude = _cli_interval(a.amplitude, "--amplitude")
    frequency = _cli_interval(a.frequency, "--frequency")
    true_plant = _true_plant_arg(getattr(a, "true_plant", None))
    try:
        spec_text = Path(a.spec).read_text()
    except OSError as exc:
        raise SmcgenIOError(f"cannot read the spec {a.spec}: {exc.strerror or exc}") from None
    parse_objective(a.objective)  # a bad objective before any artifact is looked up
    art = resolve_artifacts(a.spec, a.artifacts, write=False)
    t0 = time.perf_counter()
    pb = Problem.build(
        art,
        vary,
        objective=a.objective,
        scenarios=a.scenario or None,
        samples=a.samples or 0,
        x0_spread=a.x0_spread,
        amplitude=amplitude,
        frequency=frequency,
        noise_seeds=a.noise_seeds,
        true_plant=true_plant,
        worst_case=bool(getattr(a, "worst_case", False)),
        method=a.method,
        workers=a.workers,
        progress=not a.no_progress,
    )
    with pb:
        res = tune(pb, method=a.method, max_evaluations=a.max_evaluations)
    res.wall_s = time.perf_counter() - t0
    write_tune(res, out, spec_text)
    _print_report(res, a.method, out)
    if res.verify is not None and not res.verify["passed"]:
        log.error("tuned.toml fails the check(s) %s of smcgen verify", ", ".join(res.verify["failed"]))
        return 1
    return 0


def _print_report(res: TuneResult, method: str, out: Path) -> None:
    """The command's report on stdout (as ``smcgen sweep``'s)."""
    pb = res.problem
    names = ", ".join(f"{k} = {_short(v)}" for k, v in res.tuned.items())
    print(f"{pb.art.name}: {method} over {len(pb.draws)} run(s) of {', '.join(pb.scenarios)}, law {pb.law}")
    print(f"  objective {pb.objective.text}: baseline {res.baseline_objective:.6g}, tuned {res.tuned_objective:.6g}")
    if res.heldout["tuned"] is not None:
        print(
            f"  held-out ({res.heldout['draws']['runs']} draws): baseline {res.heldout['baseline']:.6g}, "
            f"tuned {res.heldout['tuned']:.6g}"
        )
    # CONTRACT.md 5.9: whether the designs do their job, nominally and on the held-out draws
    verdicts = {sc: str(m.get("verdict")) for sc, m in res.tuned_metrics.items()}
    print("  tuned verdicts: " + ", ".join(f"{sc} {v}" for sc, v in verdicts.items()))
    if res.heldout.get("settled") is not None:
        st = res.heldout["settled"]
        runs = res.heldout["draws"]["runs"]
        print(f"  settled on held-out draws: baseline {st['baseline']}, tuned {st['tuned']} of {runs}")
    if all(v != "settled" for v in verdicts.values()) and not (res.heldout.get("settled") or {}).get("tuned"):
        log.warning("tune: no settling design was found (the tuned design settles in no scenario and on no draw)")
    if res.sign is not None:
        print(
            f"  with the spec's sgn switching: baseline {res.sign['baseline']['objective']:.6g}, "
            f"tuned {res.sign['tuned']['objective']:.6g}"
        )
    print(f"  tuned: {names}")
    print(f"  {res.evaluations} evaluations, {pb.simulations} simulations, {res.wall_s:.1f} s")
    print(f"results: {out}")


def _short(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return f"{v:.6g}" if isinstance(v, float) else str(v)
