"""``smcgen paper -o OUT``: the paper's section 4, the comparison with [1] and the ablations.

One command reproduces Figures 2-10 (proposed law against the reference
method of [1]), the metrics table of every law in every scenario, the ablation
of the paper's contributions (i)-(iv), the cost and gain of the switching
functions sign / sat / tanh, the verification report and the paper audit (or
a pointer to it), and an index ``OUT/README.md``.  ``OUT/claims.json`` gives
every claim of section 4 its verdict under the spec's own choices and under
one-at-a-time variations of the choices the paper leaves open (CONTRACT.md 5.6;
the variations run through the sweep machinery, a process pool);
``OUT/results.md`` says the same with the numbers of this run, puts the paper
beside ours and compares the baselines at matched control effort
(``docs/results.md`` is a copy of it).

The order: the plan's runs here (the figures need their arrays), the
matched-effort bisections here (each step needs the last), then every run the
claims read under the variations and the fair comparison in one sweep, then
verification, audit, tables, claims and figures.

The paper spec is package data (``smcgen/apps/paper/plasma_torch.toml``, a
byte-identical copy of the repository's ``derivation/plasma_torch.toml``), so the
command runs from any folder of any install.  Every number goes through
:func:`smcgen.engines.simulator.simulate` on the generated artifacts, found by
:func:`smcgen.build.pipeline.resolve_artifacts`: the artifacts ``generated/<name>`` under
the current folder, read-only, when they are current for the spec, otherwise the
spec generated into the cache folder (``$SMCGEN_CACHE``).  Nothing but ``OUT`` is
written: everything goes into a staging folder beside ``OUT`` and is moved into
``OUT`` at the end, so that a failed run leaves ``OUT`` as it was.

This module is an application of the public API: it imports only names of the
top-level ``smcgen`` namespace and the ``__all__`` of public modules.
"""

from __future__ import annotations

import json
import logging
import math
import os
import platform
import shutil
import sys
import tempfile
import time
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
from tqdm import tqdm

import smcgen
from smcgen import METRIC_DEFINITIONS as DEFINITIONS
from smcgen import (
    Artifacts,
    SimulationError,
    SimulationResult,
    SmcgenError,
    SmcgenWarning,
    SpecError,
    atomic_write,
    json_safe,
    read_toml,
    resolve_artifacts,
    simulate,
    spec_hash,
    stale_reason,
)

from .chattering import run_chattering
from .claims import OMEGA_OFF, Context, Study, claim_runs, conditions, evaluate, results_markdown
from .compare import baselines, fair_comparison, fair_runs, figure_notes, side_by_side
from .data import ABRUPT_WINDOW, PAPER_SPEC, SCENARIOS, SPEC_RESOURCE, TRUE_BOUND, packaged_spec
from .study import EFFORT_MEASURES, Match, PaperMetrics, Run, make_run, match_effort, run_many
from .tables import METRIC_COLUMNS, Column, csv_table, markdown_table

__all__ = ["ABRUPT_WINDOW", "PAPER_SPEC", "SPEC_RESOURCE", "TRUE_BOUND", "packaged_spec", "run_paper"]

log = logging.getLogger(__name__)

#: the v_max of the guard "saturate" condition: 10 mu (as docs/spec.md and tests/test_reliability.py use it)
V_MAX_FACTOR = 10.0
LOW_GAIN = 5.0  # mu = eta for the low-gain ablation: below the abrupt disturbance's amplitude 7.5
DELTAS = (0.05, 0.1, 0.2)  # boundary layers of sat / tanh: below, between and above the sampled-loop limits


class OutputError(SmcgenError, OSError):
    """OUT cannot be written; exit status 2."""

    exit_code = 2


# -- the run plan ---------------------------------------------------------------------------------


_run = make_run


@dataclass(frozen=True)
class Row:
    """A table row: which run, under which labels."""

    table: str
    label: str
    run: Run
    gains: str = ""


def _metrics_rows() -> list[Row]:
    laws: tuple[tuple[str, str, dict[str, Any] | None], ...] = (
        ("proposed (21)-(24)", "adaptive", {}),
        ("barrier (29) from t = 0", "barrier", {}),
        ("fixed gain (13), true bound", "fixed", None),
        ("reference [1]", "reference", {}),
    )
    rows = []
    for scen in SCENARIOS:
        for label, law, ov in laws:
            over = {"v": TRUE_BOUND[scen]} if ov is None else ov
            rows.append(Row("metrics", label, _run(scen, law, **over)))
    return rows


def _ablation_rows(m: int) -> list[Row]:
    blocks: tuple[tuple[str, dict[str, Any]], ...] = (
        ("paper: μ = η = 150", {}),
        (f"low: μ = η = {LOW_GAIN:g}", {"mu": LOW_GAIN, "reference.eta": LOW_GAIN}),
    )
    rows = []
    for gains, g in blocks:
        for scen in ("nominal", "abrupt", "noise"):
            variants: list[tuple[str, str, dict[str, Any]]] = [
                ("proposed", "adaptive", {}),
                ("(i)/(iii) φ ≡ 0 (γ = 0)", "adaptive", {"gamma": [0.0] * m}),
                ("(ii) σ = s (ω → 0)", "adaptive", {"omega": OMEGA_OFF}),
                ("(iv) adaptive gain only (switch_fraction = 0)", "adaptive", {"switch_fraction": 0.0}),
                ("fixed gain (13), true bound", "fixed", {"v": TRUE_BOUND[scen]}),
            ]
            if TRUE_BOUND[scen] != TRUE_BOUND["nominal"]:
                variants.append(
                    (
                        f"fixed gain (13), bound of 4.2 ({TRUE_BOUND['nominal']:g})",
                        "fixed",
                        {"v": TRUE_BOUND["nominal"]},
                    )
                )
            variants.append(("reference [1]", "reference", {}))
            rows += [Row("ablation", label, _run(scen, law, **g, **ov), gains) for label, law, ov in variants]
    return rows


def _switching_rows() -> list[Row]:
    kinds: list[tuple[str, dict[str, Any]]] = [("sign (the paper)", {})]
    for name in ("sat", "tanh"):
        kinds += [(f"{name}, δ = {d:g}", {"switching": name, "boundary_layer": d}) for d in DELTAS]
    rows = []
    for scen in ("nominal", "abrupt"):
        rows += [Row("switching", f"proposed, {k}", _run(scen, "adaptive", **ov)) for k, ov in kinds]
        rows += [
            Row("switching", f"reference [1], {k}", _run(scen, "reference", **ov))
            for k, ov in (kinds[0], kinds[-1 - len(DELTAS)])
        ]  # sign and sat with the largest delta
    return rows


#: runs whose arrays the figures need: (scenario, law) of the proposed and the reference law
FIGURE_RUNS = {s: (_run(s, "adaptive"), _run(s, "reference")) for s in ("nominal", "noise", "abrupt")}


# -- artifacts --------------------------------------------------------------------------------------


def _artifacts(spec_path: Path, folder: str | Path | None = None) -> tuple[Artifacts, str]:
    """Current artifacts for the spec and a sentence saying where they come from; the repository is not written.

    ``folder`` (default ``generated/<name>`` under the current folder) is used read-only if it
    is current for the spec, else the spec is generated into the cache
    (:func:`smcgen.build.pipeline.resolve_artifacts` with ``write=False``).
    """
    raw = read_toml(spec_path)
    committed = Path(folder) if folder is not None else Path("generated") / str(raw.get("name"))
    reason = stale_reason(committed, spec_hash(raw))
    art = resolve_artifacts(spec_path, committed, write=False)
    if reason is None and Path(art.folder).resolve() == committed.resolve():
        return art, f"committed artifacts `{committed}` (current, used read-only)"
    return art, f"generated into the cache `{art.folder}` (the committed ones were not current: {reason})"


def _design(spec_path: Path) -> tuple[smcgen.Design, list[Any] | None]:
    """The paper spec's design, and its design checks where :func:`_artifacts` generated it in this process
    (derived and checked once: :func:`smcgen.generated_design`), else None (the checks are run later)."""
    spec = smcgen.load_spec(spec_path)
    generation = smcgen.generated_design(spec)
    return (smcgen.derive(spec), None) if generation is None else generation


def _check_bounds(art: Artifacts) -> dict[str, float]:
    """max |w| over the simulation grid of each scenario: must match the bound section 4 states."""
    out = {}
    for scen in SCENARIOS:
        sc = art.scenario(scen)
        n = round(sc["t_final"] / sc["dt"])
        tt = np.arange(2 * n + 1) * (sc["dt"] / 2)
        w = np.asarray(art.disturbance(scen).map(tt.size)(tt.reshape(1, -1)), float)
        wmax = float(np.abs(w).max())
        if not 0.99 * TRUE_BOUND[scen] <= wmax <= TRUE_BOUND[scen] * (1 + 1e-12):
            raise SpecError(
                f"scenario {scen}: max |w| on the grid is {wmax:.6g}, but section 4 states the bound "
                f"{TRUE_BOUND[scen]:g}; the spec's disturbance is not the paper's"
            )
        out[scen] = wmax
    return out


# -- running --------------------------------------------------------------------------------------


@dataclass
class Store:
    """Runs by key: the :func:`paper_metrics` of every run, arrays for the figures' runs."""

    art: Artifacts
    metrics: dict[str, dict[str, Any]] = field(default_factory=dict)
    runs: dict[str, Run] = field(default_factory=dict)
    results: dict[str, SimulationResult] = field(default_factory=dict)
    sim_wall: float = 0.0
    swept: int = 0
    measure: PaperMetrics | None = None  # paper_metrics with w(t) and P (set by _produce)

    def run_one(self, run: Run, keep: bool = False) -> dict[str, Any]:
        """Simulate ``run`` here (the loop engine) unless it was run; its metrics."""
        if run.key in self.metrics and (not keep or run.key in self.results):
            return self.metrics[run.key]
        t0 = time.perf_counter()
        res = simulate(self.art, run.scenario, run.law, overrides=run.as_dict())
        self.sim_wall += time.perf_counter() - t0
        assert self.measure is not None
        self.metrics[run.key] = self.measure(res)
        self.runs[run.key] = run
        if keep:
            self.results[run.key] = res
        return self.metrics[run.key]

    def run_all(self, runs: Iterable[Run], keep: set[str], bar: tqdm[Any]) -> None:
        for run in runs:
            if run.key in self.metrics:
                continue
            bar.set_postfix_str(run.key[:48], refresh=False)
            self.run_one(run, keep=run.key in keep)
            bar.update(1)

    def sweep(self, runs: Iterable[Run], bar: tqdm[Any]) -> None:
        """The runs not yet run, through the sweep machinery (a process pool); metrics only.

        One step of the progress bar: the pool returns the metrics all at once, and how many runs the claims'
        conditions read is known only after the matching, so counting them would move the bar's total."""
        todo = [r for r in _unique(runs) if r.key not in self.metrics]
        if todo:
            bar.set_postfix_str(f"sweep: {len(todo)} runs", refresh=True)
            t0 = time.perf_counter()
            assert self.measure is not None
            self.metrics.update(run_many(self.art, todo, metrics=self.measure))
            self.sim_wall += time.perf_counter() - t0
            self.runs.update({r.key: r for r in todo})
            self.swept += len(todo)
        bar.update(1)

    def m(self, run: Run) -> dict[str, Any]:
        return self.metrics[run.key]

    def lookup(self, scenario: str, law: str, **overrides: Any) -> dict[str, Any]:
        """The metrics of a run of the plan (KeyError if it was not run)."""
        return self.metrics[_run(scenario, law, **overrides).key]


def _unique(runs: Iterable[Run]) -> list[Run]:
    seen: dict[str, Run] = {}
    for r in runs:
        seen.setdefault(r.key, r)
    return list(seen.values())


def _matches(store: Store, ctx: Context, bar: tqdm[Any]) -> list[Match]:
    """Each baseline's gains scaled to the proposed law's energy and peak |u| (nominal), by bisection here."""
    prop = store.run_one(_run("nominal", "adaptive"))
    out = []
    for law, (gains, bracket) in baselines(ctx).items():
        for measure in EFFORT_MEASURES:
            bar.set_postfix_str(f"matching {law}: {measure}", refresh=True)

            def measure_of(ov: dict[str, Any], law: str = law, measure: str = measure) -> float:
                return float(store.run_one(_run("nominal", law, **ov))[measure])

            out.append(match_effort(measure_of, gains, float(prop[measure]), law=law, measure=measure, bracket=bracket))
            bar.update(1)  # one step per matched law and measure (its bisection's runs are not counted)
    return out


def _steps(runs: int, ctx: Context, figures: int) -> int:
    """The progress bar's total, known before the first run: the plan's runs, one step per matched law and
    measure, the claims' sweep, verification, audit, the tables (2), the figures and the robustness study."""
    return runs + len(baselines(ctx)) * len(EFFORT_MEASURES) + 1 + 4 + figures + 1


# -- tables -------------------------------------------------------------------------------------------


def _rows(store: Store, rows: list[Row]) -> list[dict[str, Any]]:
    out = []
    for r in rows:
        d = dict(store.m(r.run))
        d.update(
            table=r.table,
            gains=r.gains,
            variant=r.label,
            run_scenario=r.run.scenario,
            run_law=r.run.law,
            overrides=json.dumps(r.run.as_dict(), sort_keys=True),
        )
        out.append(d)
    return out


CSV_KEYS = (
    "table",
    "gains",
    "variant",
    "run_scenario",
    "run_law",
    "overrides",
    "status",
    "reach_time",
    "switch_time",
    "settling_band",
    "settling_time",
    "iae",
    "ise",
    "control_energy",
    "peak_abs_u",
    "control_total_variation",
    "u_sign_changes",
    "u_sign_change_fraction",
    "max_abs_sigma_after_switch",
    "max_abs_sigma_after_reach",
    "residual_x1",
    "residual_x2",
    "residual_s",
    "residual_sigma",
    "x1_peak_in_window",
    "vhat_peak_in_window",
    "max_vhat",
    "final_vhat",
    "guard_events",
    "guard_episodes",
    "final_norm",
    "wall_s_per_run",
)
LABEL = Column("variant", "law / variant", "s")
SCEN = Column("run_scenario", "scenario", "s")
GAINS = Column("gains", "gains", "s")
WINDOW_COLS = (Column("x1_peak_in_window", "peak abs x1, 5–10 s"), Column("vhat_peak_in_window", "peak v̂, 5–10 s"))


def _write_tables(stage: Path, store: Store, plan: dict[str, list[Row]]) -> None:
    met = _rows(store, plan["metrics"])
    md = [
        "# Metrics: every law in every scenario\n",
        "Section 4's plant (34)-(36) with the gains of 4.2; the fixed law (13) gets the true bound "
        f"of each run ({TRUE_BOUND['nominal']:g} in 4.2 and 4.3 (a), {TRUE_BOUND['abrupt']:g} in 4.3 (b)). "
        "Law `barrier` is (29) from t = 0 with guard `readapt`: where |σ(0)| ≥ ε its guard engages at the first "
        "sample and it continues as the adaptive law (one guard episode).\n",
        markdown_table(met, (SCEN, LABEL, *METRIC_COLUMNS)),
        f"\nDefinitions: {DEFINITIONS}\n",
    ]
    atomic_write(stage / "metrics.md", "\n".join(md))
    atomic_write(stage / "metrics.csv", csv_table(met, CSV_KEYS))

    abl = _rows(store, plan["ablation"])
    sw = _rows(store, plan["switching"])
    cols = (
        GAINS,
        SCEN,
        LABEL,
        *METRIC_COLUMNS[:9],
        METRIC_COLUMNS[10],
        *METRIC_COLUMNS[11:13],
        *WINDOW_COLS,
        METRIC_COLUMNS[14],
    )
    md = [
        "# Ablation: what each contribution buys\n",
        "The proposed law against itself without φ (contributions (i)/(iii): γ = 0 makes (4) the linear "
        "surface F x1 + x2), without the terminal integral term of (12) (contribution (ii): ω = 0, σ = s), "
        "without the barrier phase (contribution (iv): switch_fraction = 0, adaptive gain (23) only), with the "
        "fixed gain (13) and the known bound, and against the reference method [1]. "
        f"Two gain levels: the paper's μ = η = 150, and μ = η = {LOW_GAIN:g} (below the amplitude 7.5 of the "
        "abrupt disturbance), where the switching gain no longer swamps the disturbance and the adaptation "
        "has to do the work.\n",
        markdown_table(abl, cols),
        "\n# Switching function: what sat and tanh cost in accuracy and gain in chattering\n",
        "The paper's gains; `switching` 0 sign, 1 sat(σ/δ), 2 tanh(σ/δ) with boundary layer δ "
        "(runtime parameters of the same generated code). In the sampled loop the boundary layer is "
        "linear with slope (v̂ + μ)/δ, so σ_k+1 ≈ (1 − (v̂ + μ) dt/δ) σ_k: it chatters (period-2 orbit) "
        "for δ < (v̂ + μ) dt/2 and settles without overshoot for δ > (v̂ + μ) dt.\n",
        markdown_table(sw, (SCEN, LABEL, *METRIC_COLUMNS[:13])),
        f"\nDefinitions: {DEFINITIONS}\n",
    ]
    atomic_write(stage / "ablation.md", "\n".join(md))
    atomic_write(stage / "ablation.csv", csv_table(abl + sw, CSV_KEYS))


# -- verification and audit ----------------------------------------------------------------------------


def _verification(
    stage: Path, spec_path: Path, design: smcgen.Design, given: list[Any] | None = None
) -> tuple[int, int, list[Any] | None]:
    """Write ``verification.md``; return the numbers of checks passed and failed, and the checks: ``given``
    (``run_checks(design)`` as this process's generation of the spec computed it) or computed here.

    A check that raises instead of returning is a bug of the check: it is
    reported in the file and counted as failed, and the rest of the paper is
    still produced.
    """
    head = f"# Verification of the paper spec `{spec_path.name}`\n\n"
    try:
        checks = smcgen.run_checks(design) if given is None else given
    except Exception as exc:  # recorded in the report and warned about, never hidden
        msg = f"{type(exc).__name__}: {exc}"
        warnings.warn(f"run_checks raised {msg}; the verification report says so", SmcgenWarning, stacklevel=2)
        atomic_write(
            stage / "verification.md",
            head + f"`run_checks(derive(spec))` raised instead of returning "
            f"its checks: `{msg}`. This is a bug in `smcgen.verify`; run `smcgen verify {PAPER_SPEC}`.\n",
        )
        return 0, 1, None
    rows = [
        {
            "name": c.name,
            "equation": c.equation,
            "result": "PASS" if c.passed else "FAIL",
            "assumption": c.assumption,
            "detail": c.detail,
        }
        for c in checks
    ]
    cols = (
        Column("name", "check", "s"),
        Column("equation", "equation", "s"),
        Column("result", "result", "s"),
        Column("assumption", "design assumption"),
        Column("detail", "detail", "s"),
    )
    n_pass = sum(c.passed for c in checks)
    text = (
        head + f"`run_checks(derive(spec))` ({len(checks)} checks, {n_pass} passed, {len(checks) - n_pass} "
        f"failed); the same as `smcgen verify {PAPER_SPEC}`.\n\n" + markdown_table(rows, cols)
    )
    atomic_write(stage / "verification.md", text)
    return n_pass, len(checks) - n_pass, list(checks)


def _audit(stage: Path, spec_path: Path, design: smcgen.Design, checks: list[Any] | None) -> str:
    """Write the paper audit into ``stage`` (from the design and checks of the verification, where they
    exist); return the index's line about it."""
    from .audit import write_audit

    path = stage / "audit.md"
    try:
        written = write_audit(path, spec_path=spec_path, design=design, checks=checks)
    except Exception as exc:  # recorded in the index and warned about, never hidden
        msg = f"{type(exc).__name__}: {exc}"
        warnings.warn(f"{AUDIT}.write_audit raised {msg}; the index says so", SmcgenWarning, stacklevel=2)
        return f"**The paper audit failed**: `{AUDIT}.write_audit` raised `{msg}` (a bug in `{AUDIT}`)."
    return f"[{written.name}]({written.name}): the paper audit (`{AUDIT}.write_audit`)."


AUDIT = "smcgen.apps.paper.audit"


def _p_of(art: Artifacts) -> tuple[tuple[float, ...], ...]:
    """The P of (3) from the artifacts' packed upper triangle."""
    vals = {e["name"]: np.asarray(e["value"], float) for e in art.manifest["parameters"]}
    r = art.n - art.m
    P = np.zeros((r, r))
    P[np.triu_indices(r)] = vals["P"]
    P = P + np.triu(P, 1).T
    return tuple(tuple(float(v) for v in row) for row in P)


def _context(art: Artifacts, design: smcgen.Design, source: str) -> Context:
    vals = {e["name"]: np.asarray(e["value"], float) for e in art.manifest["parameters"]}
    r = art.n - art.m
    P = np.asarray(_p_of(art), float)
    nom, noise = art.scenario("nominal"), art.scenario("noise")["noise"]
    a, b = art.manifest["exponent"]
    pv = design.spec.plant.parameter_values
    raw = art.manifest["spec"]
    mu = float(vals["mu"][0])
    return Context(
        epsilon=float(vals["epsilon"][0]),
        omega=float(vals["omega"][0]),
        mu=mu,
        dt=float(nom["dt"]),
        t_final=float(nom["t_final"]),
        steps=round(nom["t_final"] / nom["dt"]),
        exponent=(int(a), int(b)),
        F=vals["F"].reshape(art.m, r),
        gamma=vals["gamma"],
        P=P,
        A11=np.array(design.rf.A11.subs(pv), float),
        A12=np.array(design.rf.A12.subs(pv), float),
        Q=np.asarray(design.lyap.Q, float),
        noise_std=math.sqrt(float(np.max(noise["power"])) / noise["sample_time"]),
        noise_power=float(np.max(noise["power"])),
        noise_sample_time=float(noise["sample_time"]),
        noise_seed=int(noise["seed"]),
        true_bound=dict(TRUE_BOUND),
        low_gain=LOW_GAIN,
        deltas=DELTAS,
        window=ABRUPT_WINDOW,
        source=source,
        backend=art.backend,
        controller=dict(raw["controller"]),
        plant_parameters={k: float(v) for k, v in raw["plant"]["parameters"].items()},
        x0=tuple(float(v) for v in nom["x0"]),
        v_max=V_MAX_FACTOR * mu,
    )


# -- index ------------------------------------------------------------------------------------------------

CAPTIONS = {
    "fig02_states": "Figure 2. State trajectories x, y, z (4.2)",
    "fig03_surface_s": "Figure 3. Nonlinear sliding surface s (4); reference: its analogue ζ = G x1",
    "fig04_surface_sigma": "Figure 4. Nonsingular terminal sliding surface σ (12); reference: σ_r",
    "fig05_gains": "Figure 5. Barrier function / adaptive law: v̂ (22)-(24) and the gain k of [1] against |w(t)|, "
    "in 4.2 and with the abrupt change (the estimate of the disturbance bound)",
    "fig06_control": "Figure 6. Control inputs (4.2)",
    "fig07_states_43": "Figure 7. States (a) with noise (b) with the abrupt change",
    "fig08_surface_s_43": "Figure 8. Nonlinear sliding surface (a) with noise (b) with the abrupt change; s and σ "
    "are what the controller computes from the measurement",
    "fig09_surface_sigma_43": "Figure 9. Nonsingular terminal sliding surface (a) with noise (b) with the abrupt "
    "change",
    "fig10_control_43": "Figure 10. Control inputs (a) with noise (b) with the abrupt change; the spike of (a) is the "
    "barrier gain (24) where the noisy |σ| lands just below ε (results.md, notes on the figures)",
}


def _index(meta: dict[str, Any], audit_line: str, checks: tuple[int, int]) -> str:
    figs = "\n".join(f"- [{CAPTIONS[s]}]({s}.png) ([PDF]({s}.pdf))" for s in CAPTIONS)
    warn = (
        f"\n**{checks[1]} verification check(s) failed: see [verification.md](verification.md).**\n"
        if checks[1]
        else ""
    )
    return f"""# smcgen paper: section 4 of the paper, reproduced
{warn}
Produced by `smcgen paper` (smcgen {meta["smcgen"]}, CasADi {meta["casadi"]}, Python {meta["python"]}) in
{meta["wall_s"]:.1f} s wall time ({meta["runs"]} closed-loop runs, {meta["swept"]} of them in a process pool;
{meta["sim_wall_s"]:.1f} s of simulation).
Spec `{meta["spec"]}`; {meta["artifacts"]}; backend {meta["backend"]}.

## Results

- [results.md](results.md): every claim of section 4 with its verdict under the spec's choices and what flips it,
  the paper against ours side by side, the baselines at matched control effort, and what each contribution
  (i)-(iv) changes
- [claims.json](claims.json): the verdicts with every condition (CONTRACT.md 5.6)
- [robustness.png](robustness.png) ([JSON](robustness.json)): how much plant mismatch (a, c of (34)), input delay
  and actuator lag the design takes before it stops settling (CONTRACT.md 5.8, 5.9; docs/robustness.md)

## Figures (proposed law vs the reference method of [1])

{figs}

## Tables

- [metrics.md](metrics.md) ([CSV](metrics.csv)): every law in every scenario
- [ablation.md](ablation.md) ([CSV](ablation.csv)): contributions (i)-(iv) removed one at a time, fixed gain,
  reference, at two gain levels; switching function sign / sat / tanh

## Verification and audit

- [verification.md](verification.md): the checks of the derivation ({checks[0]} passed, {checks[1]} failed)
- {audit_line}

[runs.json](runs.json) lists every run (scenario, law, overrides) with its metrics.

![Figure 2](fig02_states.png)
"""


# -- the command ----------------------------------------------------------------------------------------


def _staging(out: Path) -> Path:
    if out.exists() and not out.is_dir():
        raise OutputError(f"-o {out}: exists and is not a folder")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        return Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.tmp-"))
    except OSError as exc:
        raise OutputError(f"-o {out}: cannot write there ({exc.strerror or exc})") from None


def _publish(stage: Path, out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
        for f in sorted(stage.iterdir()):
            os.replace(f, out / f.name)
    except OSError as exc:
        raise OutputError(f"-o {out}: cannot write there ({exc.strerror or exc})") from None


def run_paper(out: Path, *, progress: bool = True) -> None:
    """Reproduce section 4 into ``out`` (see the module docs).

    Raises
    ------
    SimulationError
        After writing everything, if a run failed numerically (the tables mark it).
    OutputError
        If ``out`` cannot be written (nothing is written).
    """
    t_start = time.perf_counter()
    out = Path(out)
    with packaged_spec() as spec_path:
        meta = _produce(out, spec_path, t_start, progress=progress)
    failed = meta["failed"]
    if meta["checks_failed"]:
        warnings.warn(
            f"{meta['checks_failed']} verification check(s) failed; see {out / 'verification.md'}",
            SmcgenWarning,
            stacklevel=2,
        )
    log.info("paper: wrote %s (%.1f s)", out / "README.md", meta["wall_s"])
    if failed:
        what = "; ".join(f"{k}: {v}" for k, v in failed.items())
        raise SimulationError(
            f"{len(failed)} run(s) failed numerically ({what}); everything computed is written to {out}, marked failed"
        )


def _disturbances(art: Artifacts, scenarios: Iterable[str]) -> dict[str, np.ndarray]:
    """w(t_k) of each scenario on its sample grid, (N, m)."""
    out = {}
    for scen in scenarios:
        sc = art.scenario(scen)
        n = round(sc["t_final"] / sc["dt"])
        tt = np.arange(n) * sc["dt"]
        out[scen] = np.asarray(art.disturbance(scen).map(n)(tt.reshape(1, -1)), float).T
    return out


def _draw_all(stage: Path, data: Any) -> None:
    """Every figure of :data:`FIGURES` into ``stage`` (module level: a worker process runs it)."""
    from .figures import FIGURES, write_figure

    for stem in FIGURES:
        write_figure(stem, stage, data)


def _draw_aside(stage: Path, data: Any) -> list[tuple[Any, Any]]:
    """The figures drawn in a worker process (``smcgen.apps.sweep.local_executor``: it dies with this one) while
    this process verifies, audits and writes the tables: ``[(pool, future)]``; none where there is one usable
    core (:func:`_figures` draws them here then)."""
    from ..sweep import local_executor, max_workers

    if max_workers() < 2:
        return []
    pool = local_executor(1)
    return [(pool, pool.submit(_draw_all, stage, data))]


def _figures(aside: list[tuple[Any, Any]], stage: Path, data: Any, bar: tqdm[Any]) -> None:
    """The figures: those drawn aside waited for (a failure there is raised here), else drawn here."""
    from .figures import FIGURES, write_figure

    if not aside:
        for stem in FIGURES:
            bar.set_postfix_str(stem, refresh=False)
            write_figure(stem, stage, data)
            bar.update(1)
        return
    bar.set_postfix_str("figures", refresh=False)
    pool, future = aside.pop()
    try:
        future.result()
    finally:
        pool.shutdown(wait=True, cancel_futures=True)
    bar.update(len(FIGURES))


def _stop_aside(aside: list[tuple[Any, Any]]) -> None:
    """A drawing still running when the paper run fails: its worker stopped before the staging folder goes."""
    from ..sweep import terminate_executor

    for pool, _ in aside:
        terminate_executor(pool)


def _produce(out: Path, spec_path: Path, t_start: float, *, progress: bool) -> dict[str, Any]:
    """Everything of :func:`run_paper` but the final messages; returns the run's metadata."""
    from .figures import FIGURES, FigureData
    from .robustness import write_robustness

    stage = _staging(out)
    aside: list[tuple[Any, Any]] = []  # the figures' worker while it draws (_draw_aside)
    try:
        art, source = _artifacts(spec_path)
        _check_bounds(art)
        design, given = _design(spec_path)
        plan = {"metrics": _metrics_rows(), "ablation": _ablation_rows(art.m), "switching": _switching_rows()}
        runs = _unique(
            [r.run for rows in plan.values() for r in rows] + [r for pair in FIGURE_RUNS.values() for r in pair]
        )
        keep = {r.key for pair in FIGURE_RUNS.values() for r in pair}
        store = Store(art)
        store.measure = PaperMetrics.of(art, _p_of(art))
        ctx = _context(art, design, source)
        with tqdm(
            total=_steps(len(runs), ctx, len(FIGURES)), desc="smcgen paper", unit="step", disable=not progress,
            file=sys.stderr,
        ) as bar:  # fmt: skip
            store.run_all(runs, keep, bar)
            matches = _matches(store, ctx, bar)
            conds = conditions(ctx, matches)
            store.sweep(claim_runs(store.lookup, ctx, conds) + fair_runs(ctx, matches), bar)
            data = FigureData(
                pairs={s: (store.results[a.key], store.results[b.key]) for s, (a, b) in FIGURE_RUNS.items()},
                disturbance=_disturbances(art, FIGURE_RUNS),
                window=ABRUPT_WINDOW,
                epsilon=ctx.epsilon,
            )
            aside += _draw_aside(stage, data)  # the figures beside what follows, on the second core
            study = evaluate(store.lookup, ctx, conds, matches)
            bar.set_postfix_str("verification", refresh=False)
            n_pass, n_fail, checks = _verification(stage, spec_path, design, given)
            bar.update(1)
            bar.set_postfix_str("audit", refresh=False)
            audit_line = _audit(stage, spec_path, design, checks)
            bar.update(1)
            bar.set_postfix_str("tables", refresh=False)
            _write_tables(stage, store, plan)
            _write_claims(stage, store, ctx, study)
            run_chattering(stage, art)  # chattering.md/json, figures/chattering.png (issue 24)
            bar.update(2)
            bar.set_postfix_str("robustness", refresh=False)
            write_robustness(stage, art)  # CONTRACT.md 5.8/5.9: where the design stops settling (docs/robustness.md)
            bar.update(1)
            _figures(aside, stage, data, bar)
        # the plan's runs must run; a condition's run that fails is a finding, reported in results.md
        failed = {r.key: store.metrics[r.key]["status"] for r in runs if store.metrics[r.key]["status"] != "ok"}
        meta: dict[str, Any] = {
            "smcgen": smcgen.__version__,
            "casadi": ca.CasadiMeta.version(),
            "python": platform.python_version(),
            "spec": str(spec_path),
            "artifacts": source,
            "backend": art.backend,
            "runs": len(store.metrics),
            "swept": store.swept,
            "sim_wall_s": store.sim_wall,
            "wall_s": time.perf_counter() - t_start,
            "failed": failed,
        }
        runs_json = {
            "meta": meta,
            "runs": [
                {
                    "key": r.key,
                    "scenario": r.scenario,
                    "law": r.law,
                    "overrides": r.as_dict(),
                    "metrics": store.metrics[r.key],
                }
                for r in store.runs.values()
            ],
        }
        atomic_write(stage / "runs.json", json.dumps(json_safe(runs_json), indent=1, allow_nan=False) + "\n")
        atomic_write(stage / "README.md", _index(meta, audit_line, (n_pass, n_fail)))
        _publish(stage, out)
    finally:
        _stop_aside(aside)
        shutil.rmtree(stage, ignore_errors=True)
    return meta | {"checks_failed": n_fail}


def _write_claims(stage: Path, store: Store, ctx: Context, study: Study) -> None:
    """``claims.json`` and ``results.md``."""
    m = store.lookup
    sections = [side_by_side(m, ctx), fair_comparison(m, ctx, study.matches), figure_notes(m, ctx, study)]
    atomic_write(stage / "claims.json", json.dumps(json_safe(study.claims_json()), indent=1, allow_nan=False) + "\n")
    atomic_write(stage / "results.md", results_markdown(m, ctx, study, sections))
