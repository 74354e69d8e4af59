"""``smcgen export``: the controller alone as standalone C, for hardware.

Written into the output folder (``P = <name>_<law>``)::

    P_casadi.c, P_casadi.h   CasADi's code for <name>_controller_<law>, untouched (no CasADi runtime)
    P.c, P.h                 a small API: a struct with the parameters, the controller state and
                             fixed work arrays; P_init() and P_step(c, y, u)
    example_main.c           reads measurements y (n numbers a line) on stdin, prints u and the log
    export.json              what was exported, from which spec, the parameter layout, the build line

``P_step`` calls the generated function with the work arrays in the struct:
no heap memory is used anywhere (the generated code has no malloc, the test
checks it).  The numbers of the spec are the defaults ``P_init`` loads; every
one is a runtime parameter (``c->p[P_P_<name>]``), as in the simulator.  Where
the spec leaves ``x1_ref`` out, the x1 part of the scenario's ``x0`` is used (the
simulator's default), and ``export.json`` says so.

Compile with ``cc -std=c99 -O2 P.c P_casadi.c example_main.c -lm``.  With
``-Wall -Wextra -Werror -pedantic`` one suppression is needed, for CasADi's
output only: ``-Wno-unused-parameter`` (the generated functions take work
vectors ``iw``, ``w`` and a memory index ``mem`` that an SX function does not
use).  The wrapper itself compiles without it.

``P_step`` is ``P_eval`` (u and the log, the controller state not advanced) then
``P_commit``.  The targets of CONTRACT.md 5.12 (docs/export.md): ``--precision single``
(float, :func:`smcgen.apps.export_targets.single_precision`, with a closed-loop check on the
host), ``--target cortex-m4`` (:mod:`smcgen.apps.export_targets`), ``--fmu``
(:mod:`smcgen.apps.export_fmu`), ``--x1-ref latch``; :mod:`smcgen.apps.export_outputs` builds
them in a temporary folder before anything is written.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import numpy.typing as npt

from smcgen import (
    Artifacts,
    CodegenError,
    SpecError,
    atomic_write,
    controller_function,
    file_sha256,
    initial_state,
    limit_vector,
    log_fields,
    structure_of,
)

__all__ = ["STRICT_FLAGS", "SUPPRESSIONS", "export_controller"]

#: warnings CasADi's generated C needs switched off under -Wall -Wextra -Werror -pedantic, and why
SUPPRESSIONS = {
    "-Wno-unused-parameter": "CasADi's generated functions take the work vectors iw, w and the memory index mem; "
    "an SX function without work vectors does not read them",
}
STRICT_FLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic")


def _c_number(v: float, single: bool = False) -> str:
    text = repr(float(v)) if np.isfinite(v) else "0.0"
    if single:
        text += "f" if ("." in text or "e" in text) else ".0f"
    return text


@dataclass(frozen=True)
class _CApi:
    """What the small C API (``P.h``, ``P.c``) is written from: its prefix ``P`` and CasADi's function ``fn``,
    the sizes, the numbers ``P_init`` loads, the names of the controller state and of the log, what
    ``export.json`` says of the export (``meta``), and the options: actuator limits, the tracked reference's
    function, the latched x1_ref's (offset, size) in p, single precision."""

    P: str
    fn: str
    n: int
    m: int
    nlog: int
    p: npt.NDArray[np.float64]
    xc0: npt.NDArray[np.float64]
    dt: float
    table: list[dict[str, Any]]
    state_names: list[str]
    log_names: list[str]
    meta: dict[str, Any]
    limits: dict[str, Any] | None
    lim: npt.NDArray[np.float64] | None
    track: str | None
    latch: tuple[int, int] | None
    single: bool


def _api_header(api: _CApi) -> str:
    P, fn, n, m, nlog, meta = api.P, api.fn, api.n, api.m, api.nlog, api.meta
    nc, npar, limits, track, latch = len(api.xc0), len(api.p), api.limits, api.track, api.latch
    table, state_names, log_fields = api.table, api.state_names, api.log_names
    U = P.upper()
    lim_lines = []
    if track is not None:
        lim_lines += [
            " *",
            f" * Reference tracking (CONTRACT.md 5.2): {P}_step takes the sample time t_k = k dt and computes",
            f" * ref = [x_r(t_k) ({n}), d/dt x2r(t_k) ({m})] with {track} (scenario {meta['scenario']!r},",
            " * in the plant parameters of c->p); the law runs on the error e = y - x_r.",
        ]
    if limits is not None:
        lim_lines = [
            " *",
            " * Actuator limits (CONTRACT.md 5.3): u is the applied input ubar_k =",
            " * clip(clip(u_k, ubar_{k-1} - du_max, ubar_{k-1} + du_max), -u_max, u_max) of the commanded",
            f" * u_k (the log's ucmd); c->lim = [u_max ({m}), du_max ({m})], INFINITY where not limited;",
            " * ubar_{k-1} is the last entries of xc (0 after init/reset); anti_windup "
            f"{limits['anti_windup']!r}"
            + (": the integrator states hold while ubar != u." if limits["anti_windup"] == "freeze" else "."),
        ]
    lines = [
        f"/* {P}.h: the {meta['law']} controller of spec {meta['name']!r}, exported by smcgen {meta['smcgen']}.",
        " *",
        f" * Sampled-data controller, sample time dt (default {meta['dt']!r} s, scenario {meta['scenario']!r}):",
        f" * call {P}_step once per sample with the measured state y; it returns u and advances the",
        " * controller state (CONTRACT.md section 3, steps 1-3 and 5).",
        f" * Controller state xc: {', '.join(state_names)}.",
        f" * log after each step: {', '.join(log_fields)}.",
        *lim_lines,
        *(
            [
                " *",
                f" * x1_ref is latched (smcgen export --x1-ref latch): the first {P}_eval after init or reset",
                f" * writes the x1 part of its measurement{' error e = y - x_r' if track is not None else ''} into "
                f"p[{latch[0]}..{latch[0] + latch[1] - 1}];",
                " * the first commit keeps it; no scenario's x0 is built in.",
            ]
            if latch is not None
            else []
        ),
        " * No heap memory: the struct holds everything, work arrays included.",
        " */",
        f"#ifndef {U}_H",
        f"#define {U}_H",
        "",
        f'#include "{P}_casadi.h"',
        "",
        f"#define {U}_N {n}        /* measured states y */",
        f"#define {U}_M {m}        /* inputs u */",
        f"#define {U}_NC {nc}       /* controller state */",
        f"#define {U}_NP {npar}      /* parameters */",
        f"#define {U}_NLOG {nlog}     /* log entries */",
        *([f"#define {U}_NLIM {2 * m}     /* actuator limits: u_max, du_max */"] if limits is not None else []),
        *([f"#define {U}_NREF {n + m}     /* reference input: x_r, d/dt x2r */"] if track is not None else []),
        "",
        "/* offsets of the parameters in p (row-major; a symmetric matrix: its upper triangle) */",
    ]
    tied = {
        "F": "tied to P by (3)",
        "P": "DERIVED: solved from (3) with F and Q",
    }
    for e in table:
        note = f", {tied[e['name']]}" if e["name"] in tied else ""
        lines.append(
            f"#define {U}_P_{c_name(e['name'])} {e['offset']}  /* {e['name']}, shape {e['shape']}, "
            f"{e['size']} value(s){note} */"
        )
    lines += [
        "",
        "/* F and P are one design: P solves (3), (A11 - A12 F)^T P + P (A11 - A12 F) = -Q.  Never",
        " * write F (or P) alone into p: export again with the new numbers, which re-solves P,",
        " *     smcgen export SPEC --set 'F=[[...]]' -o DIR     (or smcgen.runtime.gate.resolve in Python),",
        f" * and copy the new {P}_p0.  The other entries of p may be set freely within the spec's rules. */",
    ]
    lines += [
        "",
        "typedef struct {",
        f"    casadi_real p[{U}_NP];        /* parameters, loaded by {P}_init */",
        "    casadi_real dt;                 /* sample time */",
        f"    casadi_real xc[{U}_NC];       /* controller state */",
        f"    casadi_real log[{U}_NLOG];    /* of the last step */",
        *(
            [f"    casadi_real lim[{U}_NLIM];    /* u_max, du_max (INFINITY: no limit) */"]
            if limits is not None
            else []
        ),
        "    /* private */",
        *(["    int latched;                    /* x1_ref latched since init/reset */"] if latch is not None else []),
        f"    casadi_real xc_next[{U}_NC];",
        f"    const casadi_real *arg[{fn}_SZ_ARG];",
        f"    casadi_real *res[{fn}_SZ_RES];",
        f"    casadi_int iw[{fn}_SZ_IW + 1];",
        f"    casadi_real w[{fn}_SZ_W + 1];",
        *(
            [
                f"    casadi_real ref[{U}_NREF];",
                f"    casadi_real rdot[{U}_N];",
                "    casadi_real t;",
                f"    const casadi_real *rf_arg[{track}_SZ_ARG];",
                f"    casadi_real *rf_res[{track}_SZ_RES];",
                f"    casadi_int rf_iw[{track}_SZ_IW + 1];",
                f"    casadi_real rf_w[{track}_SZ_W + 1];",
            ]
            if track is not None
            else []
        ),
        f"}} {P}_t;",
        "",
        "/* the spec's parameters, dt"
        + (", the actuator limits" if limits is not None else "")
        + " and the initial controller state */",
        f"void {P}_init({P}_t *c);",
        "/* the controller state back to its value at t = 0 (parameters kept) */",
        f"void {P}_reset({P}_t *c);",
        *(
            [
                f"/* ref[{U}_NREF] = [x_r(t), d/dt x2r(t)]; 0 on success */",
                f"int {P}_reference({P}_t *c, casadi_real t, casadi_real *ref);",
                f"/* one sample at t_k: y[{U}_N] in, u[{U}_M] out; 0 on success ({P}_eval, then {P}_commit) */",
                f"int {P}_step({P}_t *c, casadi_real t, const casadi_real *y, casadi_real *u);",
                f"/* u[{U}_M] and c->log of sample t_k from y[{U}_N], the controller state not advanced; "
                "0 on success */",
                f"int {P}_eval({P}_t *c, casadi_real t, const casadi_real *y, casadi_real *u);",
            ]
            if track is not None
            else [
                f"/* one sample: y[{U}_N] in, u[{U}_M] out; 0 on success ({P}_eval, then {P}_commit) */",
                f"int {P}_step({P}_t *c, const casadi_real *y, casadi_real *u);",
                f"/* u[{U}_M] and c->log from y[{U}_N], the controller state not advanced; 0 on success */",
                f"int {P}_eval({P}_t *c, const casadi_real *y, casadi_real *u);",
            ]
        ),
        f"/* advance the controller state to the one the last {P}_eval computed */",
        f"void {P}_commit({P}_t *c);",
        "",
        f"#endif /* {U}_H */",
        "",
    ]
    return "\n".join(lines)


def _api_source(api: _CApi) -> str:
    P, fn, p, xc0, dt, lim = api.P, api.fn, api.p, api.xc0, api.dt, api.lim
    track, r, single, latch = api.track, api.n - api.m, api.single, api.latch
    U = P.upper()
    pvals = ",\n    ".join(", ".join(_c_number(v, single) for v in p[i : i + 4]) for i in range(0, len(p), 4))
    xvals = ", ".join(_c_number(v, single) for v in xc0)
    zero = _c_number(0.0, single)
    lim_decl = lim_init = lim_arg = includes = ref_fn = reset_latch = latch_code = commit_latch = ""
    if latch is not None:
        reset_latch = "\n    c->latched = 0;"
        commit_latch = "\n    c->latched = 1;"
        e1 = "y[i] - c->ref[i]" if track is not None else "y[i]"
        cond = "(rc == 0) && (c->latched == 0)" if track is not None else "c->latched == 0"
        latch_code = (
            f"\n    if ({cond}) {{\n        for (i = 0; i < {latch[1]}; ++i) {{\n"
            f"            c->p[{latch[0]} + i] = {e1};\n        }}\n    }}"
        )
    step_args, call_args = "const casadi_real *y, casadi_real *u", "y, u"
    eval_decl = "\n    int rc;" + ("\n    int i;" if latch is not None else "")
    eval_first = ""
    if track is not None:
        step_args, call_args = "casadi_real t, const casadi_real *y, casadi_real *u", "t, y, u"
        eval_first = f"\n    rc = {P}_reference(c, t, c->ref);"
        lim_arg = "\n    c->arg[4] = c->ref;"
        ref_fn = f"""
int {P}_reference({P}_t *c, casadi_real t, casadi_real *ref) {{
    int i;
    int rc;
    c->t = t;
    c->rf_arg[0] = &c->t;
    c->rf_arg[1] = c->p;  /* the plant parameters are the first entries of p */
    c->rf_res[0] = ref;
    c->rf_res[1] = c->rdot;
    rc = 0;
    if ({track}(c->rf_arg, c->rf_res, c->rf_iw, c->rf_w, 0) != 0) {{
        rc = 1;
    }}
    if (rc == 0) {{
        for (i = 0; i < {U}_M; ++i) {{
            ref[{U}_N + i] = c->rdot[{r} + i];
        }}
    }}
    return rc;
}}
"""
    if lim is not None:
        lvals = ", ".join("INFINITY" if v == np.inf else _c_number(v, single) for v in lim)
        includes = "#include <math.h>\n"
        lim_decl = f"\n    static const casadi_real {P}_lim0[{U}_NLIM] = {{{lvals}}};"
        lim_init = f"\n    for (i = 0; i < {U}_NLIM; ++i) {{\n        c->lim[i] = {P}_lim0[i];\n    }}"
        lim_arg += f"\n    c->arg[{5 if track is not None else 4}] = c->lim;"
    call = f"rc = 0;\n    if ({fn}(c->arg, c->res, c->iw, c->w, 0) != 0) {{\n        rc = 1;\n    }}"
    if track is not None:
        body = f"""
    if (rc == 0) {{
        c->arg[0] = y;
        c->arg[1] = c->xc;
        c->arg[2] = c->p;
        c->arg[3] = &c->dt;{lim_arg.replace(chr(10), chr(10) + "    ")}
        c->res[0] = u;
        c->res[1] = c->xc_next;
        c->res[2] = c->log;
        {call.replace(chr(10), chr(10) + "    ")}
    }}"""
    else:
        body = f"""
    c->arg[0] = y;
    c->arg[1] = c->xc;
    c->arg[2] = c->p;
    c->arg[3] = &c->dt;{lim_arg}
    c->res[0] = u;
    c->res[1] = c->xc_next;
    c->res[2] = c->log;
    {call}"""
    return f"""/* {P}.c: see {P}.h. */
{includes}#include "{P}.h"

void {P}_reset({P}_t *c) {{
    static const casadi_real {P}_xc0[{U}_NC] = {{{xvals}}};
    int i;
    for (i = 0; i < {U}_NC; ++i) {{
        c->xc[i] = {P}_xc0[i];
    }}
    for (i = 0; i < {U}_NLOG; ++i) {{
        c->log[i] = {zero};
    }}{reset_latch}
}}

void {P}_init({P}_t *c) {{
    static const casadi_real {P}_p0[{U}_NP] = {{
        {pvals.replace(chr(10), chr(10) + "    ")}
    }};{lim_decl}
    int i;
    for (i = 0; i < {U}_NP; ++i) {{
        c->p[i] = {P}_p0[i];
    }}{lim_init}
    c->dt = {_c_number(dt, single)};
    {P}_reset(c);
}}
{ref_fn}
int {P}_eval({P}_t *c, {step_args}) {{{eval_decl}{eval_first}{latch_code}{body}
    return rc;
}}

void {P}_commit({P}_t *c) {{
    int i;
    for (i = 0; i < {U}_NC; ++i) {{
        c->xc[i] = c->xc_next[i];
    }}{commit_latch}
}}

int {P}_step({P}_t *c, {step_args}) {{
    int rc = {P}_eval(c, {call_args});
    if (rc == 0) {{
        {P}_commit(c);
    }}
    return rc;
}}
"""


def _example(P: str, track: bool = False) -> str:
    U = P.upper()
    if track:
        return f"""/* example_main.c: run the exported controller on measurements read from stdin.
 *
 * Input: one sample a line, t_k then {U}_N numbers (the measured state y).
 * Output: one line a sample: u ({U}_M numbers), then the log ({U}_NLOG numbers), %.17g.
 * Build: cc -std=c99 -O2 {P}.c {P}_casadi.c example_main.c -lm -o controller
 */
#include <stdio.h>
#include "{P}.h"

/* one number from stdin into a casadi_real (double or float: the export's precision) */
static int read_real(casadi_real *v) {{
    double d;
    if (scanf("%lf", &d) != 1) return 0;
    *v = (casadi_real)d;
    return 1;
}}

int main(void) {{
    {P}_t ctrl;
    casadi_real t, y[{U}_N], u[{U}_M];
    int i;
    {P}_init(&ctrl);
    for (;;) {{
        if (!read_real(&t)) return 0;
        for (i = 0; i < {U}_N; ++i) {{
            if (!read_real(&y[i])) return 1;
        }}
        if ({P}_step(&ctrl, t, y, u)) return 2;
        for (i = 0; i < {U}_M; ++i) printf("%s%.17g", i ? " " : "", (double)u[i]);
        for (i = 0; i < {U}_NLOG; ++i) printf(" %.17g", (double)ctrl.log[i]);
        printf("\\n");
    }}
}}
"""
    return f"""/* example_main.c: run the exported controller on measurements read from stdin.
 *
 * Input: one sample a line, {U}_N numbers (the measured state y).
 * Output: one line a sample: u ({U}_M numbers), then the log ({U}_NLOG numbers), %.17g.
 * Build: cc -std=c99 -O2 {P}.c {P}_casadi.c example_main.c -lm -o controller
 */
#include <stdio.h>
#include "{P}.h"

/* one number from stdin into a casadi_real (double or float: the export's precision) */
static int read_real(casadi_real *v) {{
    double d;
    if (scanf("%lf", &d) != 1) return 0;
    *v = (casadi_real)d;
    return 1;
}}

int main(void) {{
    {P}_t ctrl;
    casadi_real y[{U}_N], u[{U}_M];
    int i;
    {P}_init(&ctrl);
    for (;;) {{
        for (i = 0; i < {U}_N; ++i) {{
            if (!read_real(&y[i])) return i == 0 ? 0 : 1;
        }}
        if ({P}_step(&ctrl, y, u)) return 2;
        for (i = 0; i < {U}_M; ++i) printf("%s%.17g", i ? " " : "", (double)u[i]);
        for (i = 0; i < {U}_NLOG; ++i) printf(" %.17g", (double)ctrl.log[i]);
        printf("\\n");
    }}
}}
"""


def c_name(name: str) -> str:
    """A parameter name as a C identifier part (``reference.G`` -> ``reference_G``)."""
    return name.replace(".", "_")


PRECISIONS = ("double", "single")
TARGETS = ("host", "cortex-m4")
X1_REF = ("scenario", "latch")


def _choice(option: str, value: str, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        raise SpecError(f"{option}: expected one of {list(allowed)}, found {value!r}")


def export_controller(  # noqa: PLR0913  public API: art, out_dir, law, scenario, overrides, options
    art: Artifacts,
    out_dir: str | Path,
    law: str | None = None,
    scenario: str | None = None,
    overrides: dict[str, Any] | None = None,
    *,
    force: bool = False,
    precision: str = "double",
    target: str = "host",
    fmu: bool = False,
    x1_ref: str = "scenario",
) -> Path:
    """Write the standalone C controller of ``law`` into ``out_dir``; see the module docstring.

    The numbers are the spec's, with ``overrides`` applied through :mod:`smcgen.runtime.gate` (the
    spec's rules and design checks; P re-solved from (3)).  ``precision``, ``target``, ``fmu``
    and ``x1_ref`` as ``smcgen export --precision/--target/--fmu/--x1-ref`` (docs/export.md).
    Everything is built and checked in a temporary folder first; nothing is written into
    ``out_dir`` unless all of it succeeded.

    Raises
    ------
    SpecError
        Unknown law, scenario or option value; ``x1_ref="latch"`` where x1_ref is given.
    SmcgenIOError
        A tool of the target is missing, a build fails, a self-test does not pass (exit 4).
    CodegenError
        The output folder cannot be written.
    """
    from smcgen import __version__

    _choice("--precision", precision, PRECISIONS)
    _choice("--target", target, TARGETS)
    _choice("--x1-ref", x1_ref, X1_REF)
    rv = art.resolve(law, scenario, overrides, force=force)
    law = rv.law
    entry = art.law_entry(law)
    scen = art.scenario(rv.scenario.name)
    scen["dt"] = rv.scenario.dt
    sc, m = rv.scenario, art.m
    st = structure_of(art, law, limits=sc.limited, freeze=rv.controller.anti_windup == "freeze", track=rv.tracks)
    track = rv.reference["function"] if rv.tracks and rv.reference is not None else None
    P = f"{art.name}_{law}"
    ctrl = controller_function(art.manifest, st)
    p, xc0 = rv.p, initial_state(st, rv.xc0, m)
    limits = None
    lim = None
    if st.limits:
        limits = {"u_max": sc.u_max, "du_max": sc.du_max, "anti_windup": rv.controller.anti_windup}
        lim = limit_vector(sc.u_max, sc.du_max, m)
    state_names = entry["controller_state"] + ([f"ubar_prev{i + 1}" for i in range(m)] if st.limits else [])
    table = art.manifest["parameters"]
    x1_entry = next(e for e in table if e["name"] == "x1_ref")
    from_x0 = any(v is None for v in x1_entry["value"]) and "x1_ref" not in (overrides or {})
    latch = _latch(art, x1_entry, from_x0) if x1_ref == "latch" else None
    api = _CApi(
        P=P,
        fn=ctrl.name(),
        n=art.n,
        m=m,
        nlog=ctrl.size1_out(2),
        p=p,
        xc0=xc0,
        dt=float(scen["dt"]),
        table=table,
        state_names=state_names,
        log_names=log_fields(m, st),
        meta={"name": art.name, "law": law, "scenario": scen["name"], "dt": float(scen["dt"]), "smcgen": __version__},
        limits=limits,
        lim=lim,
        track=track,
        latch=latch,
        single=precision == "single",
    )
    produced = _casadi_code(art, api, ctrl)
    produced[f"{P}.h"] = _api_header(api).encode()
    produced[f"{P}.c"] = _api_source(api).encode()
    produced["example_main.c"] = _example(P, track is not None).encode()
    record = _record(art, rv, api, _plant_of(sc), any(v is None for v in x1_entry["value"]))
    if api.single or target != "host" or fmu or latch is not None:
        record["precision"] = precision
        record["x1_ref"] = (
            "latched at the first sample" if latch is not None else "the scenario's x0" if from_x0 else "given"
        )
        if api.single:
            record["build"] += " (single precision: add -Wdouble-promotion; it compiles with it and -Werror)"
    extra: dict[str, bytes] = {}
    if api.single or target != "host" or fmu:
        from .export_outputs import derived_outputs
        from .export_targets import Exported

        exported = Exported(art, rv, st, P, produced, p, lim, latch, api.meta)
        extra, more = derived_outputs(exported, precision=precision, target=target, fmu=fmu, out_dir=Path(out_dir))
        record.update(more)
    produced.update(extra)
    return _write_export(Path(out_dir), produced, record)


def _plant_of(sc: Any) -> dict[str, Any] | None:
    """CONTRACT.md 5.8: the scenario's plant where it is not the model (None where it is)."""
    if not (sc.true_plant or sc.delay or sc.actuator_tau is not None):
        return None
    return {"true_plant": dict(sc.true_plant), "delay": int(sc.delay),
            "actuator_tau": None if sc.actuator_tau is None else list(sc.actuator_tau)}  # fmt: skip


def _latch(art: Artifacts, x1_entry: dict[str, Any], from_x0: bool) -> tuple[int, int]:
    """``--x1-ref latch``: the (offset, size) of x1_ref in p, refused where x1_ref is not the scenario's x0's."""
    if art.manifest.get("normal_form") is not None:  # CONTRACT.md 5.10: x1_ref is in z = T(y), not in y
        raise SpecError(
            "--x1-ref latch: not supported with plant.output (the latched x1_ref would be the measurement's, "
            "x1_ref is in the coordinates z = T(y)); give controller.x1_ref or drop --x1-ref latch"
        )
    if not from_x0:
        raise SpecError(
            "--x1-ref latch: x1_ref is given (controller.x1_ref or --set x1_ref); latching replaces only "
            "an x1_ref the spec leaves out: drop --x1-ref latch"
        )
    return (int(x1_entry["offset"]), int(x1_entry["size"]))


def _casadi_code(art: Artifacts, api: _CApi, ctrl: Any) -> dict[str, bytes]:
    """CasADi's C for the controller (and the tracked reference), by file name; in float for single precision."""
    with tempfile.TemporaryDirectory(prefix="smcgen-export-") as tmp:
        opts: dict[str, Any] = {"with_header": True, "static_aux": True}
        if api.single:
            opts["casadi_real"] = "float"
        cg = ca.CodeGenerator(f"{api.P}_casadi.c", opts)
        cg.add(ctrl)
        if api.track is not None:
            cg.add(art.manifest.deserialize(api.track))
        cg.generate(tmp + "/")
        produced = {q.name: q.read_bytes() for q in Path(tmp).iterdir()}
    if api.single:
        from .export_targets import single_precision

        produced = {k: single_precision(v.decode()).encode() for k, v in produced.items()}
    return produced


def _record(art: Artifacts, rv: Any, api: _CApi, plant: dict[str, Any] | None, x1_ref_from_x0: bool) -> dict[str, Any]:
    """export.json before the options' entries: what was exported, from which spec, the parameter layout."""
    P, p = api.P, api.p
    return {
        **api.meta,
        "spec_hash": art.manifest["spec_hash"],
        "function": api.fn,
        "n": api.n,
        "m": api.m,
        "controller_state": api.state_names,
        "log_fields": api.log_names,
        "limits": api.limits,
        "reference": None if rv.reference is None else {**rv.reference, "tracked": api.track is not None},
        # CONTRACT.md 5.8: the scenario's plant that is not the model (the controller is the model's; the
        # closed loops of --precision single and --fmu simulate this plant)
        **({"plant": plant} if plant is not None else {}),
        "parameters": [
            {
                "name": e["name"],
                "offset": e["offset"],
                "size": e["size"],
                "shape": e["shape"],
                "value": p[e["offset"] : e["offset"] + e["size"]].tolist(),
            }
            for e in api.table
        ],
        "x1_ref_from_x0": x1_ref_from_x0,
        "initial_controller_state": api.xc0.tolist(),
        "overrides": rv.overrides,
        "forced": list(rv.forced),
        "build": f"cc {' '.join(STRICT_FLAGS)} {' '.join(SUPPRESSIONS)} -O2 {P}.c {P}_casadi.c example_main.c -lm",
        "suppressions": SUPPRESSIONS,
    }


def _write_export(out_dir: Path, produced: dict[str, bytes], record: dict[str, Any]) -> Path:
    """The files into ``out_dir``, then export.json with their hashes."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        for fname in sorted(produced):
            atomic_write(out_dir / fname, produced[fname])
        record["files"] = {f: file_sha256(out_dir / f) for f in sorted(produced)}
        atomic_write(out_dir / "export.json", json.dumps(record, indent=1) + "\n")
    except OSError as exc:
        raise CodegenError(f"cannot write the export into {out_dir}: {exc}") from None
    return out_dir


def run_cli(a: Any) -> int:
    """``smcgen export SPEC [--precision] [--target] [--fmu] [--x1-ref] -o DIR``."""
    from smcgen import parse_set, resolve_artifacts

    overrides = parse_set(getattr(a, "set", None) or [])
    art = resolve_artifacts(a.spec, a.artifacts)
    law = a.law or art.manifest["law"]
    out = Path(a.out) if a.out else Path("results") / art.name / f"export_{law}"
    precision = getattr(a, "precision", None) or "double"
    target = getattr(a, "target", None) or "host"
    export_controller(
        art,
        out,
        law,
        a.scenario,
        overrides,
        force=getattr(a, "force", False),
        precision=precision,
        target=target,
        fmu=bool(getattr(a, "fmu", False)),
        x1_ref=getattr(a, "x1_ref", None) or "scenario",
    )
    P = f"{art.name}_{law}"
    print(
        f"exported the {law} controller of {art.name} into {out}"
        + (" (single precision)" if precision == "single" else "")
    )
    print(f"  build: cd {out} && cc -std=c99 -O2 {P}.c {P}_casadi.c example_main.c -lm -o controller")
    record = json.loads((out / "export.json").read_text())
    for tname, t in record.get("targets", {}).items():
        if tname == "host":
            continue
        ps = t["per_step"]
        print(
            f"  {tname} ({t['precision']}): self-test passed, max |u error| {t['selftest']['max_abs_u_error']:.3g}; "
            f".text {t['text_bytes']} B, .data {t['data_bytes']} B, .bss {t['bss_bytes']} B, "
            f"stack {t['stack_bytes']} B, "
            f"{ps['instructions_max']} instructions per step (max)"
        )
        print(f"  self-test: {t['selftest_command']}")
    chk = record.get("single_precision_check")
    if chk:
        print(
            f"  single precision closed loop on the host: same verdict as double: {chk['same_verdict']}, "
            f"max state deviation {chk['max_abs_state_deviation']:.3g}, final {chk['final_state_deviation']:.3g}"
        )
    for f in record.get("fmu", {}).get("files", []):
        print(f"  FMU: {out / f}")
    return 0
