"""The mutation suite of issue 10: plant a bug, show that ``smcgen verify`` (and the tests) catch it.

A test tool, not part of the package.  Each :class:`Mutation` replaces one snippet of
``src/smcgen`` (it must occur exactly once) in a temporary copy of the package; then, in a fresh
interpreter on that copy:

1. the paper spec's ``nominal`` scenario is simulated with every law (the design's own functions
   in CasADi's VM: nothing compiled, nothing written) and compared with the unmutated run: a
   mutation *changes the closed loop* when some law's trajectory moves by more than 1e-9
   relative (:data:`MOVED`);
2. ``smcgen verify derivation/plasma_torch.toml --json`` runs; the mutation is *caught* when it exits
   1 and the failing checks are listed;
3. with ``--tests`` (the full form), the independent comparison of the test suite
   (:data:`SUITE`) runs on the copy too and must fail.

Every mutation that changes the closed loop must be caught by verify.  One that does not
change it (a guard that never engages in this scenario, say) is reported and must still be
caught where a check can see it (``caught_anyway``); the catalogue says which.

``python tests/mutations.py`` runs the whole catalogue (about 8 s a mutation, two at a time; the drivers forked
from an interpreter that has imported the libraries once, tests/forkserver.py)
and prints the table, whose column "verify alone" says for each bug whether ``smcgen verify`` by itself
exits 1 (each mutation records the expectation, ``verify_alone``, and where verify does not catch it,
``suite``, the tests that do); ``--tests`` adds the test-suite column; ``--only ID,ID``.
``tests/test_mutations.py`` runs the subsets :data:`FAST`, :data:`FAST_26` and :data:`FAST_26_MORE` in CI:
one bug of each layer, and of tracking, limits, B(x), sub-steps, the gate, adaptive super-twisting and the
implicit switching.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import forkserver

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "derivation" / "plasma_torch.toml"
MOVED = 1e-9
SUITE = ["tests/test_against_independent.py", "tests/test_implicit.py"]
#: the paper's spec with sub-steps, limits with freeze and tracking (issue 26)
VARIANT = "tests/specs/plasma_verify.toml"
#: the variant with the law adaptive_super_twisting (CONTRACT.md 5.7), and the plant with B(x) (5.4)
AST_SPEC = "tests/specs/plasma_ast.toml"
BX_SPEC = "tests/specs/plasma_bx.toml"


@dataclass(frozen=True)
class Mutation:
    """One planted bug: ``old`` replaced by ``new`` in ``src/smcgen/<file>``."""

    id: str
    file: str
    old: str
    new: str
    what: str
    loop: bool = True  # expected to change the paper scenario's closed loop
    spec: str = "derivation/plasma_torch.toml"  # the spec verify runs on (and whose nominal loop is compared)
    #: whether ``smcgen verify`` alone catches it (exit 1); where not, ``suite`` names the tests that do
    verify_alone: bool = True
    suite: tuple[str, ...] = ()


CATALOGUE: tuple[Mutation, ...] = (
    # ---- the 17 kinds of the audit (issue 10), adapted to the code
    Mutation("adaptive-as-fixed", "laws/adaptive.py", '"u": replace(k.u_vhat, {k.vhat: vhat}),',
             '"u": replace(k.u_vhat, {k.vhat: ctx.sym["v"]}),', "the adaptive law emitted with the fixed law's gain"),
    Mutation("abs-identity", "model/to_casadi.py", "sp.Abs: _unary(ca.fabs),", "sp.Abs: _unary(lambda v: v),",
             "Abs translated to the identity in the SymPy -> CasADi visitor"),
    Mutation("rk4-k3-w0", "emit/codegen.py", "k3 = rhs(x + dt / 2 * k2, uk, wh, p)", "k3 = rhs(x + dt / 2 * k2, uk, w0, p)",
             "the RK4 stage k3 takes w(t_k) instead of w(t_k + dt/2)"),
    Mutation("switching-sign", "laws/ntsm.py", "sw = sigma.applyfunc(ctx.switching)",
             "sw = sigma.applyfunc(lambda z: -ctx.switching(z))", "the switching function's sign flipped"),
    Mutation("phi-unsquared", "derivation/design.py", "ratio = (x1.T * x1)[0] / (x1_ref.T * x1_ref)[0]",
             "ratio = sp.sqrt((x1.T * x1)[0]) / (x1_ref.T * x1_ref)[0]", "phi of (5) with an unsquared norm"),
    Mutation("guard-inverted", "derivation/design.py", 'table.add("guard", sym["saturate"], GUARD_CODES[c.guard], ())',
             'table.add("guard", sym["saturate"], 1 - GUARD_CODES[c.guard], ())', "the guard flag's mapping inverted",
             loop=False),
    Mutation("a21-into-f", "model/regform.py", "A21 = _no_delta(res.jacobian(x1)).subs(zero)",
             "A21 = -_no_delta(res.jacobian(x1)).subs(zero)",
             "A21 with a flipped sign, absorbed into f", loop=False),
    Mutation("c1-sign", "derivation/design.py", "C1 = F - Phi * rf.A12.T * P  # (4)", "C1 = F + Phi * rf.A12.T * P  # (4)",
             "C1 of (4) with the sign of its Phi term flipped"),
    Mutation("phidot-factor", "derivation/design.py", "phidot = sp.Matrix([(sp.Matrix([phi[i]]).jacobian(x1) * x1dot)[0]",
             "phidot = sp.Matrix([(sp.Matrix([phi[i]]).jacobian(x1) * 2 * x1dot)[0]", "d(phi)/dt off by a factor 2"),
    Mutation("power-inverted", "laws/ntsm.py", "sp_ = ctx.s.applyfunc(lambda z: spow(z, sp.Rational(a, b)))",
             "sp_ = ctx.s.applyfunc(lambda z: spow(z, sp.Rational(b, a)))", "s^(a/b) of (12) as s^(b/a)"),
    Mutation("integrator-no-dt", "laws/adaptive.py", "I_next = k.I + ctx.dt * k.spow", "I_next = k.I + k.spow",
             "the adaptive law's integral I advanced without dt"),
    Mutation("adaptation-squared", "laws/adaptive.py", "va + ctx.dt * Gam * nsig, mode < half",
             "va + ctx.dt * Gam * nsig**2, mode < half", "(23): v_a adapted with |sigma|^2"),
    Mutation("barrier-24-sign", "laws/ntsm.py", "nsig / (eps - nsig)", "nsig / (eps + nsig)",
             "the barrier function (24) with eps + |sigma|"),
    Mutation("switch-rule", "laws/adaptive.py", "nsig <= sf * eps)", "nsig <= eps)",
             "the switch rule (22) without its fraction"),
    Mutation("mu-dropped", "laws/ntsm.py", "(vhat + mu) * sw", "vhat * sw", "the gain mu dropped from (13)/(21)"),
    Mutation("f-dropped", "derivation/design.py", "(C1 * rf.A12 + rf.A22) * x2 + rf.f", "(C1 * rf.A12 + rf.A22) * x2",
             "f(x) left out of the equivalent control"),
    Mutation("gate-P-scaled", "runtime/gate/resolver.py", "P = P_design if P_design is not None else solve_3(Acl, Q)",
             "P = P_design if P_design is not None else 1.0000001 * solve_3(Acl, Q)",
             "the runtime's P of (3), where an override moves it, scaled by 1 + 1e-7", loop=False),
    # ---- more kinds
    Mutation("super-twisting-z-sign", "laws/super_twisting.py", "z_next = z - ctx.dt * k2",
             "z_next = z + ctx.dt * k2", "super-twisting's integral term with the wrong sign"),
    Mutation("reference-rate", "laws/reference.py", "k + ctx.dt * rate * nsr", "k + rate * nsr",
             "the method of [1]: k' integrated without dt"),
    Mutation("sign-as-tanh", "model/to_casadi.py", "sp.sign: _unary(ca.sign),", "sp.sign: _unary(ca.tanh),",
             "sign translated to tanh in the visitor"),
    Mutation("rk4-weights", "emit/codegen.py", "x_next = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)",
             "x_next = x + dt / 6 * (k1 + 2 * k2 + k3 + 2 * k4)", "the RK4 weights of the step swapped"),
    # ---- the implicit switching of CONTRACT.md 5.11 (the paper spec runs sgn: caught by implicit_inclusion_5_11)
    Mutation("implicit-layer", "laws/symbolic.py", "den = sp.Max(norm, layer, IMPLICIT_FLOOR, evaluate=False)",
             "den = sp.Max(norm, 2 * layer, IMPLICIT_FLOOR, evaluate=False)",
             "the implicit multiplier with twice its layer (sigma+ is not brought to 0)", loop=False),
    Mutation("implicit-as-sign", "laws/ntsm.py", "sw = ctx.implicit(sw, implicit_ball(sigma, ctx.dt * (vhat + mu)))",
             "sw = ctx.implicit(sw, sigma.applyfunc(sp.sign))", "the explicit sgn planted as the implicit multiplier",
             loop=False),
    Mutation("implicit-st-threshold", "laws/super_twisting.py", "thr = [h**2 * g for g in g2]", "thr = [h * g for g in g2]",
             "implicit super-twisting with the threshold h k2 in place of h^2 k2", loop=False),
    Mutation("param-order", "emit/codegen.py", "            memo[s] = p[k]\n", "            memo[s] = p[min(k + 1, p.shape[0] - 1)]\n",
             "the generated code reads the parameter vector off by one"),
    # ---- issue 26: tracking, limits, sub-steps, the gate, the switching codes (VARIANT: what the paper never runs)
    Mutation("sat-fmax", "model/to_casadi.py", "sp.Min: _fold(ca.fmin),", "sp.Min: _fold(ca.fmax),",
             "Min translated to fmax (sat broken; the paper spec runs sgn)", loop=False),
    Mutation("tracking-feedforward-sign", "derivation/design.py",
             "f_tilde = rf.f + rf.A21 * xr[:r, :] + rf.A22 * xr[r:, :] - x2r_dot",
             "f_tilde = rf.f + rf.A21 * xr[:r, :] + rf.A22 * xr[r:, :] + x2r_dot",
             "f~ of 5.2 with + d/dt x2r", loop=False, spec=VARIANT),
    Mutation("freeze-nothing", "engines/steps.py", "held = set(REGISTRY[st.function].integrators(m))", "held = set()",
             "anti_windup = freeze holds no integrator (5.3)", spec=VARIANT),
    Mutation("substep-length", "engines/steps.py", "    h = dt / K\n", "    h = dt\n",
             "plant sub-steps of length dt instead of dt/K (5.5)", spec=VARIANT),
    Mutation("gate-keeps-P", "runtime/gate/resolver.py", "P, Q, checks = _design(A11, A12, F,",
             'P, Q, checks = _design(A11, A12, np.array(man.spec["controller"]["F"], float),',
             "the gate solves (3) with the spec's F whatever the override (keeps the spec's P)", loop=False),
    # ---- issue 26 item 11: limits, B(x), the new laws
    Mutation("limit-rate-ignored", "engines/steps.py",
             "v = ca.fmin(ca.fmax(u[i], prev[i] - lim[m + i]), prev[i] + lim[m + i])", "v = u[i]",
             "the rate limit du_max of 5.3 ignored (only u_max clips)", spec=VARIANT),
    Mutation("bx-at-origin", "derivation/design.py", "    inv = rf.B.inv()\n",
             "    inv = rf.B.inv().subs({v: 0 for v in plant.x})\n",
             "B(x)^-1 of 5.4 evaluated at x = 0 (the constant B(0) in the equivalent control)", spec=BX_SPEC),
    Mutation("ast-adaptation-sign", "laws/adaptive_super_twisting.py", "sp.sign(sp.Abs(s[i]) - band)",
             "sp.sign(band - sp.Abs(s[i]))", "adaptive super-twisting's gain shrinks outside the band, grows inside",
             spec=AST_SPEC),
    Mutation("ast-beta-sign", "laws/adaptive_super_twisting.py",
             "z_next = sp.Matrix([z[i] - dt * beta_gain * alpha[i] * sw[i] for i in range(m)])",
             "z_next = sp.Matrix([z[i] + dt * beta_gain * alpha[i] * sw[i] for i in range(m)])",
             "adaptive super-twisting's integral term with the wrong sign", spec=AST_SPEC),
)  # fmt: skip

#: the subset run in CI (tests/test_mutations.py): one of each layer (law, visitor, step, design, code generator)
FAST = ("adaptive-as-fixed", "abs-identity", "rk4-k3-w0", "switching-sign", "param-order")
#: issue 26's bugs run in CI too (tests/test_mutations.py), each against its spec's own baseline: a switching
#: code the paper does not run, tracking and freeze on the variant (the rest in tests/test_verify_blind_spots.py)
FAST_26 = ("sat-fmax", "tracking-feedforward-sign", "freeze-nothing")
#: issue 26 item 11: the rest of tracking/limits/sub-steps/the gate, B(x) and the new laws (adaptive
#: super-twisting, implicit switching), also in CI (tests/test_mutations.py)
FAST_26_MORE = (
    "substep-length",
    "gate-keeps-P",
    "implicit-as-sign",
    "limit-rate-ignored",
    "bx-at-origin",
    "ast-adaptation-sign",
)

_DRIVER = r"""
import json, sys, warnings
import numpy as np
warnings.simplefilter("ignore")
from smcgen.model.spec import load_spec
from smcgen.derivation.design import derive
from smcgen.engines.simulator import simulate
from smcgen.verify.artifacts import memory_artifacts
spec = sys.argv[1]
d = derive(load_spec(spec))
art = memory_artifacts(d)
traj = {}
for law in d.law_names:
    try:
        with np.errstate(all="ignore"):
            r = simulate(art, "nominal", law, force=True)
        traj[law] = np.vstack([r.x, r.x_final]).tolist()
    except Exception as exc:
        traj[law] = repr(exc)
import contextlib, io
import smcgen.derivation.design as design_module
from smcgen.cli import main
# `smcgen verify SPEC` derives SPEC again: the same (mutated) code on the same content, so it is given the
# design derived above instead of a second derivation of it
derive_anew = design_module.derive
design_module.derive = lambda s: d if s.hash == d.spec.hash else derive_anew(s)
buf = io.StringIO()
with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
    rc = main(["verify", spec, "--json"])
try:
    failed = [c["name"] for c in json.loads(buf.getvalue())["checks"] if c["status"] == "fail"]
except Exception:
    failed = ["(no JSON: " + buf.getvalue()[:200] + ")"]
json.dump({"trajectories": traj, "verify_exit": rc, "failed": failed}, sys.stdout)
"""


def _copy_package(tmp: Path) -> Path:
    src = tmp / "src"
    shutil.copytree(ROOT / "src" / "smcgen", src / "smcgen", ignore=shutil.ignore_patterns("__pycache__"))
    return src


def _apply(src: Path, mut: Mutation) -> None:
    path = src / "smcgen" / mut.file
    text = path.read_text()
    count = text.count(mut.old)
    if count != 1:
        raise AssertionError(f"mutation {mut.id}: {mut.old!r} occurs {count} times in {mut.file} (expected once)")
    path.write_text(text.replace(mut.old, mut.new))


def _env(src: Path, cache: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    env["SMCGEN_CACHE"] = str(cache)
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def _run_driver(src: Path, cache: Path, spec: Path, timeout: float = 600) -> tuple[int, str, str]:
    """``python -c _DRIVER spec`` with the mutated copy ``src`` first on the path, in ``cache``: the exit
    status, stdout and stderr (forked from an interpreter that has imported the libraries once,
    tests/forkserver.py: the same code as in a fresh interpreter, without its 2-3 s of imports)."""
    env = {k: v for k, v in _env(src, cache).items() if os.environ.get(k) != v}
    files = cache.parent / "driver.stdout", cache.parent / "driver.stderr"
    res = forkserver.run(_DRIVER, [str(spec)], cwd=cache, out=files, env=env, path=str(src), timeout=timeout)
    return res.returncode, res.stdout, res.stderr


def _drive(src: Path, cache: Path, spec: Path = SPEC) -> dict[str, Any]:
    code, stdout, stderr = _run_driver(src, cache, spec)
    if code != 0:
        return {"trajectories": {}, "verify_exit": None, "failed": [], "error": stderr[-2000:]}
    result: dict[str, Any] = json.loads(stdout)
    return result


def baseline(workdir: Path, spec: str | None = None) -> dict[str, Any]:
    """The unmutated run (trajectories of every law in the nominal scenario, verify's outcome) of ``spec``
    (default the paper's)."""
    where = workdir / ("baseline" if spec is None else "baseline-" + Path(spec).stem)
    src = _copy_package(where)
    (where / "cache").mkdir()
    return _drive(src, where / "cache", SPEC if spec is None else ROOT / spec)


def moved(base: dict[str, Any], run: dict[str, Any]) -> float:
    """The largest relative move of a law's trajectory (inf where a run failed or has another length)."""
    import numpy as np

    worst = 0.0
    for law, ref in base["trajectories"].items():
        got = run["trajectories"].get(law)
        if isinstance(ref, str) or isinstance(got, str) or got is None:
            if ref != got:
                return float("inf")
            continue
        a, b = np.asarray(ref, float), np.asarray(got, float)
        if a.shape != b.shape or not np.all(np.isfinite(b)):
            return float("inf")
        worst = max(worst, float(np.abs(a - b).max() / max(1e-300, float(np.abs(a).max()))))
    return worst


def run_mutation(mut: Mutation, base: dict[str, Any], workdir: Path, *, tests: bool = False) -> dict[str, Any]:
    """Plant ``mut`` in a copy, run the driver (and the suite's independent comparison with ``tests``)."""
    tmp = workdir / mut.id
    src = _copy_package(tmp)
    _apply(src, mut)
    cache = tmp / "cache"
    cache.mkdir()
    run = _drive(src, cache, ROOT / mut.spec)
    move = moved(base, run) if "error" not in run else float("inf")
    row: dict[str, Any] = {
        "id": mut.id,
        "what": mut.what,
        "spec": mut.spec,
        "moved": move,
        "changes_loop": move > MOVED,
        "verify_exit": run.get("verify_exit"),
        "failed": run.get("failed", []),
        "caught": run.get("verify_exit") == 1 or "error" in run,
        "error": run.get("error"),
    }
    if tests:
        out = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *SUITE],
            env=_env(src, cache),
            capture_output=True,
            text=True,
            timeout=1800,
            cwd=str(ROOT),
        )
        row["suite_fails"] = out.returncode != 0
    return row


def run_catalogue(ids: list[str] | None = None, *, tests: bool = False, workers: int = 2) -> list[dict[str, Any]]:
    muts = [m for m in CATALOGUE if ids is None or m.id in ids]
    with tempfile.TemporaryDirectory(prefix="smcgen-mut-") as tmp:
        work = Path(tmp)
        bases = {s: baseline(work, None if s == str(SPEC.relative_to(ROOT)) else s) for s in {m.spec for m in muts}}
        for s, base in bases.items():
            if "error" in base or base["verify_exit"] != 0:
                raise SystemExit(f"the unmutated package does not verify {s}: {base.get('error') or base['failed']}")
        with ThreadPoolExecutor(max_workers=workers) as pool:
            return list(pool.map(lambda m: run_mutation(m, bases[m.spec], work, tests=tests), muts))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--only", help="comma-separated mutation ids")
    ap.add_argument("--fast", action="store_true", help="the CI subset")
    ap.add_argument("--tests", action="store_true", help="also run the test suite's independent comparison")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    ids = a.only.split(",") if a.only else (list(FAST) if a.fast else None)
    rows = run_catalogue(ids, tests=a.tests, workers=a.workers)
    bad = 0
    print(
        "| mutation | what | spec | moves the loop by | verify alone | failing checks |"
        + (" suite |" if a.tests else "")
    )
    print("|---|---|---|---|---|---|" + ("---|" if a.tests else ""))
    by_id = {m.id: m for m in CATALOGUE}
    for r in rows:
        mut = by_id[r["id"]]
        if r["caught"]:
            verdict = "yes (exit 1)"
        elif mut.suite:
            verdict = f"no (exit {r['verify_exit']}): the tests catch it ({', '.join(mut.suite)})"
        else:
            verdict = f"no (exit {r['verify_exit']}): MISSED"
        if r["changes_loop"] and not r["caught"] and not mut.suite:
            bad += 1
        if r["caught"] != mut.verify_alone:
            bad += 1  # the catalogue's expectation no longer holds: the report says so
        if a.tests and r["changes_loop"] and not r.get("suite_fails"):
            bad += 1
        failed = ", ".join(r["failed"][:6]) + (" ..." if len(r["failed"]) > 6 else "")
        suite = (" fails |" if r.get("suite_fails") else " passes |") if a.tests else ""
        print(
            f"| `{r['id']}` | {r['what']} | {Path(r['spec']).name} | {r['moved']:.2g} | {verdict} | {failed} |{suite}"
        )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
