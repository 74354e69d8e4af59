"""``smcgen export --fmu``: FMI 2.0 co-simulation FMUs of the exported controller (CONTRACT.md 5.12).

Two FMUs are written, each a zip with ``modelDescription.xml``, ``binaries/linux64/<id>.so`` (built
here with the host C compiler) and ``sources/`` (the C it was built from, the three FMI 2.0 headers
and their BSD license):

``<name>_<law>.fmu`` (model identifier ``<name>_<law>``): the controller.
    Inputs: the measured state y, one Real per state, named as the spec's states (start: the
    scenario's x0).  Outputs: u, named as the spec's inputs, then the log of CONTRACT.md section 3
    (``s1..sm``, ``sigma1..sigmam``, ``vhat``, ``mode``, ``guard_engaged`` (the log's ``guard``: the name
    ``guard`` is the parameter), ``switched``; with actuator limits
    u is the applied input and ``ucmd1..ucmdm`` follow).  Parameters (tunable): every entry of the
    parameter vector p, named by its override key (``mu``, ``plant.a``, ``gamma[1]``, ``F[1,2]``,
    ``P[1,2]`` for the upper triangle of the symmetric P, ``reference.G[1,1]``; codes such as
    ``switching`` and ``guard`` as their numbers), then ``scenario.u_max[i]``, ``scenario.du_max[i]`` with limits;
    ``dt`` is a fixed parameter and the only step size the FMU accepts.
    Semantics of one sample k (t_k = startTime + k dt, k counted by the FMU):
    the master sets y_k (fmi2SetReal); fmi2GetReal of u or the log evaluates the controller at
    y_k and the controller state of sample k without advancing it (``P_eval``; evaluated again
    whenever an input or a parameter changed since); fmi2DoStep(t_k, dt) advances the controller
    state to sample k + 1 (``P_commit``, evaluating first if nothing was read); until an input or
    a parameter is set again the outputs hold u_k (zero-order hold over the step).  So u_k is
    available before doStep(t_k, dt), as the contract asks, and a master that reads the outputs
    after the step and sets the next inputs gets exactly simulate's sequence.
``<name>_<law>_closed_loop.fmu``: plant and controller, no inputs.
    Outputs: the plant state x_k (named as the states), then u and the log, all of sample k;
    the same parameters.  Each doStep runs section 3's sample: y = x + n_k, the controller, one
    (or K, CONTRACT.md 5.5) RK4 step with the scenario's disturbance at the stage times computed
    from k exactly as the simulator computes them, n_k from the scenario's noise draws (embedded
    as a table).  It is built from the step function the simulator runs, so ``fmpy.simulate_fmu``
    with output interval dt reproduces ``trajectory.csv`` row by row.  With a reference (5.2) the
    step's ``ref = [x_r(t_k), d/dt x2r(t_k)]`` comes from the scenario's generated reference function
    at t_k = k dt, as in the simulator.
    With the plant that is not the model (CONTRACT.md 5.8: ``true_plant``, ``delay``, ``actuator_tau``) it is
    the simulator's step of that structure: the plant's rhs at the true parameter vector (the parameters
    ``true_plant.<name>``, after the others), the delay line and the actuator state in the step's controller
    state, the time constants as the parameters ``scenario.actuator_tau[i]``; the delay is compiled structure.

No FMU state serialisation, no directional derivatives (capability flags false; those functions
return fmi2Error).  Instances are allocated with the master's ``allocateMemory``; the controller
inside is allocation-free.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import shlex
import zipfile
from pathlib import Path
from typing import TYPE_CHECKING, Any
from xml.sax.saxutils import quoteattr

import casadi as ca
import numpy as np

from smcgen import SpecError

from .export_targets import checked, compiler_argv, run_bounded, template

if TYPE_CHECKING:
    from .export_targets import Exported

__all__ = ["build_fmus", "parameter_variables"]

#: log entries renamed in the FMU: ``guard`` is also the parameter (the guard's code)
LOG_NAMES = {"guard": "guard_engaged"}
FMI_HEADERS = ("fmi2Functions.h", "fmi2FunctionTypes.h", "fmi2TypesPlatform.h")


def parameter_variables(table: list[dict[str, Any]], p: np.ndarray) -> list[tuple[str, int, float, str]]:
    """(name, index in p, value, description) of every entry of p, named by its override key."""
    out = []
    for e in table:
        shape, off, name = list(e["shape"]), int(e["offset"]), e["name"]
        if not shape:
            idx: list[tuple[int, ...]] = [()]
        elif len(shape) == 1:
            idx = [(i,) for i in range(shape[0])]
        elif e.get("symmetric"):
            idx = [(i, j) for i in range(shape[0]) for j in range(i, shape[1])]
        else:
            idx = [(i, j) for i in range(shape[0]) for j in range(shape[1])]
        for k, ij in enumerate(idx):
            label = name + ("[" + ",".join(str(v + 1) for v in ij) + "]" if ij else "")
            note = {"P": "derived from (3) with F and Q: change F, Q and P together", "F": "tied to P by (3)"}.get(name)
            out.append((label, off + k, float(p[off + k]), f"{name}{' (' + note + ')' if note else ''}"))
    return out


def _real(v: float) -> str:
    if np.isnan(v):
        return "NaN"
    if np.isinf(v):
        return "INF" if v > 0 else "-INF"
    return repr(float(v))


def _model_description(  # noqa: PLR0913  each argument one field of modelDescription.xml (both FMUs call it)
    ident: str,
    description: str,
    guid: str,
    version: str,
    variables: list[dict[str, Any]],
    sources: list[str],
    dt: float,
    t_final: float,
) -> str:
    rows = []
    for i, v in enumerate(variables):
        attrs = f'name={quoteattr(v["name"])} valueReference="{i}" description={quoteattr(v["description"])} '
        attrs += f'causality="{v["causality"]}" variability="{v["variability"]}"'
        if "initial" in v:
            attrs += f' initial="{v["initial"]}"'
        start = f' start="{_real(v["start"])}"' if "start" in v else ""
        rows.append(f"    <ScalarVariable {attrs}>\n      <Real{start}/>\n    </ScalarVariable>")
    inputs = [str(i + 1) for i, v in enumerate(variables) if v["causality"] == "input"]
    deps = f' dependencies="{" ".join(inputs)}"' if inputs else ' dependencies=""'
    outs = [f'      <Unknown index="{i + 1}"{deps}/>' for i, v in enumerate(variables) if v["causality"] == "output"]
    files = "\n".join(f'        <File name="{s}"/>' for s in sources)
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription
  fmiVersion="2.0"
  modelName={quoteattr(ident)}
  guid="{guid}"
  description={quoteattr(description)}
  generationTool="smcgen {version}"
  variableNamingConvention="structured"
  numberOfEventIndicators="0">
  <CoSimulation
    modelIdentifier="{ident}"
    canHandleVariableCommunicationStepSize="false"
    canGetAndSetFMUstate="false"
    canSerializeFMUstate="false"
    providesDirectionalDerivative="false">
    <SourceFiles>
{files}
    </SourceFiles>
  </CoSimulation>
  <DefaultExperiment startTime="0.0" stopTime="{_real(t_final)}" stepSize="{_real(dt)}"/>
  <ModelVariables>
{chr(10).join(rows)}
  </ModelVariables>
  <ModelStructure>
    <Outputs>
{chr(10).join(outs)}
    </Outputs>
    <InitialUnknowns>
{chr(10).join(outs)}
    </InitialUnknowns>
  </ModelStructure>
</fmiModelDescription>
"""


# The FMI 2.0 functions common to both FMUs.  The model part defines: struct smcgen_model, model_init,
# model_get(vr) -> double*, (1 input/parameter write may invalidate), model_eval, model_commit.
_COMMON = "\n" + template("fmu_common.c").decode("utf-8").split("\n", 1)[1]


def _controller_model(  # noqa: PLR0913  each argument a placeholder of the controller FMU's C (called once)
    P: str, n: int, m: int, nlog: int, npar: int, nlim: int, track: bool, x0: np.ndarray, dt: float
) -> str:
    """The model part of the controller FMU on the exported API (P.h)."""
    U = P.upper()
    y0 = "    " + _carray("smcgen_y0", x0)
    first_param = n + m + (nlog - m)
    tcall = "(casadi_real)(start + (double)k * s->dt), " if track else ""
    lim_get = lim_set = ""
    if nlim:
        lim_get = (
            f"    }} else if (vr < {first_param + npar + nlim}u) {{\n"
            f"        v = (double)s->c.lim[vr - {first_param + npar}u];\n"
        )
        lim_set = (
            f"    }} else if (vr < {first_param + npar + nlim}u) {{\n"
            f"        s->c.lim[vr - {first_param + npar}u] = (casadi_real)v;\n"
        )
    return f"""
typedef struct {{
    {P}_t c;
    casadi_real y[{U}_N];
    casadi_real u[{U}_M];
    double dt;  /* the sample time as the master sees it (c.dt may be a float) */
}} smcgen_model;

static void model_init(smcgen_model *s) {{
{y0}    static const double smcgen_dt0 = {dt!r};
    int i;
    {P}_init(&s->c);
    for (i = 0; i < {U}_N; ++i) {{
        s->y[i] = (casadi_real)smcgen_y0[i];
    }}
    for (i = 0; i < {U}_M; ++i) {{
        s->u[i] = (casadi_real)0;
    }}
    s->dt = smcgen_dt0;
}}

static double model_dt(const smcgen_model *s) {{ return s->dt; }}

static int model_eval(smcgen_model *s, long k, double start) {{
    (void)k; (void)start;
    return {P}_eval(&s->c, {tcall}s->y, s->u);
}}

static void model_commit(smcgen_model *s) {{ {P}_commit(&s->c); }}

static double model_get(const smcgen_model *s, fmi2ValueReference vr) {{
    double v;
    if (vr < {n}u) {{
        v = (double)s->y[vr];
    }} else if (vr < {n + m}u) {{
        v = (double)s->u[vr - {n}u];
    }} else if (vr < {first_param}u) {{
        v = (double)s->c.log[vr - {n}u];
    }} else if (vr < {first_param + npar}u) {{
        v = (double)s->c.p[vr - {first_param}u];
{lim_get}    }} else {{
        v = s->dt;
    }}
    return v;
}}

static int model_set(smcgen_model *s, fmi2ValueReference vr, double v) {{
    int rc = 0;
    if (vr < {n}u) {{
        s->y[vr] = (casadi_real)v;
    }} else if (vr < {first_param}u) {{
        rc = 1;
    }} else if (vr < {first_param + npar}u) {{
        s->c.p[vr - {first_param}u] = (casadi_real)v;
{lim_set}    }} else if (vr == {first_param + npar + nlim}u) {{
        s->dt = v;
        s->c.dt = (casadi_real)v;
    }} else {{
        rc = 1;
    }}
    return rc;
}}
"""


def _loop_model(  # noqa: PLR0913  each argument a name or size (CasADi sz_*) in the loop FMU's C
    step: str,
    wfun: str,
    n: int,
    m: int,
    nc: int,
    nlog: int,
    npar: int,
    nlim: int,
    ntheta: int,
    K: int,
    sz: tuple[int, int, int, int],
    wsz: tuple[int, int, int, int],
    rfun: str | None = None,
    rsz: tuple[int, int, int, int] = (1, 1, 0, 0),
    npt: int = 0,
    ntrue: int = 0,
    ntau: int = 0,
) -> str:
    """The model part of the closed-loop FMU on the simulator's step function (``rfun``: the reference's).

    CONTRACT.md 5.8: ``npt`` > 0 where the step takes the true plant's parameter vector ``pt`` (its first
    ``ntrue`` entries, the plant parameters, are the parameters ``true_plant.<name>``), ``ntau`` > 0 where it
    takes the actuator's time constants ``tau`` (parameters ``scenario.actuator_tau[i]``); the delay line and
    the actuator state are part of the step's controller state xc.
    """
    first_param = n + nlog
    nxt = 7 if rfun else 6
    lim_arg = pt_arg = tau_arg = ""
    if nlim:
        lim_arg, nxt = f"    s->arg[{nxt}] = s->lim;\n", nxt + 1
    if npt:
        pt_arg, nxt = f"    s->arg[{nxt}] = s->pt;\n", nxt + 1
    if ntau:
        tau_arg, nxt = f"    s->arg[{nxt}] = s->tau;\n", nxt + 1
    lim_arg += pt_arg + tau_arg
    first_true = first_param + npar + nlim
    first_tau = first_true + ntrue
    last = first_tau + ntau  # dt's value reference
    ref_decl = ref_arg = ""
    if rfun is not None:
        ref_decl = f"int {rfun}(const double **arg, double **res, long long int *iw, double *w, int mem);\n"
        ref_arg = f"""    /* the reference at t_k = k dt (CONTRACT.md 5.2): ref = [x_r(t_k), d/dt x2r(t_k)] */
    s->tr = (double)k * s->dt;
    s->rarg[0] = &s->tr;
    s->rarg[1] = s->p;
    s->rres[0] = s->xr;
    s->rres[1] = s->xrd;
    if ({rfun}(s->rarg, s->rres, s->riw, s->rwork, 0) != 0) return 1;
    for (i = 0; i < {n}; ++i) s->ref[i] = s->xr[i];
    for (i = 0; i < {m}; ++i) s->ref[{n} + i] = s->xrd[{n - m} + i];
    s->arg[6] = s->ref;
"""
    lim_get = f"    if (vr < {first_param + npar + nlim}u) return s->lim[vr - {first_param + npar}u];\n" if nlim else ""
    lim_set = (
        f"    if (vr < {first_param + npar + nlim}u) {{ s->lim[vr - {first_param + npar}u] = v; return 0; }}\n"
        if nlim
        else ""
    )
    if ntrue:
        lim_get += f"    if (vr < {first_tau}u) return s->pt[vr - {first_true}u];\n"
        lim_set += f"    if (vr < {first_tau}u) {{ s->pt[vr - {first_true}u] = v; return 0; }}\n"
    if ntau:
        lim_get += f"    if (vr < {last}u) return s->tau[vr - {first_tau}u];\n"
        lim_set += f"    if (vr < {last}u) {{ s->tau[vr - {first_tau}u] = v; return 0; }}\n"
    more_decl = (f"\n    double pt[{npt}];" if npt else "") + (f"\n    double tau[{ntau}];" if ntau else "")
    more_init = (f"\n    for (i = 0; i < {npt}; ++i) s->pt[i] = smcgen_pt0[i];" if npt else "") + (
        f"\n    for (i = 0; i < {ntau}; ++i) s->tau[i] = smcgen_tau0[i];" if ntau else "")  # fmt: skip
    return f"""
int {step}(const double **arg, double **res, long long int *iw, double *w, int mem);
int {wfun}(const double **arg, double **res, long long int *iw, double *w, int mem);
{ref_decl}
typedef struct {{
    double x[{n}], xc[{nc}], p[{npar}], lim[{max(nlim, 1)}], dt;
    double x_next[{n}], xc_next[{nc}], log[{nlog}], w[{(2 * K + 1) * m}], nz[{n}], t;
    const double *arg[{sz[0]}];
    double *res[{sz[1]}];
    long long int iw[{sz[2] + 1}];
    double work[{sz[3] + 1}];
    const double *warg[{wsz[0]}];
    double *wres[{wsz[1]}];
    long long int wiw[{wsz[2] + 1}];
    double wwork[{wsz[3] + 1}];
    double tr, xr[{n}], xrd[{n}], ref[{n + m}];
    const double *rarg[{rsz[0]}];
    double *rres[{rsz[1]}];
    long long int riw[{rsz[2] + 1}];
    double rwork[{rsz[3] + 1}];{more_decl}
}} smcgen_model;

static void model_init(smcgen_model *s) {{
    int i;
    for (i = 0; i < {n}; ++i) s->x[i] = smcgen_x0[i];
    for (i = 0; i < {nc}; ++i) s->xc[i] = smcgen_xc0[i];
    for (i = 0; i < {npar}; ++i) s->p[i] = smcgen_p0[i];
    for (i = 0; i < {nlim}; ++i) s->lim[i] = smcgen_lim0[i];
    for (i = 0; i < {nlog}; ++i) s->log[i] = 0.0;{more_init}
    s->dt = smcgen_dt0;
}}

static double model_dt(const smcgen_model *s) {{ return s->dt; }}

/* w at the stage times of sample k (CONTRACT.md 3 and 5.5): (kK + j) h, (kK + j + 1/2) h, ..., (kK + K) h */
static int model_w(smcgen_model *s, double t, double *out) {{
    s->t = t;
    s->warg[0] = &s->t;
    s->warg[1] = s->p;  /* theta: the plant parameters are the first {ntheta} entries of p */
    s->wres[0] = out;
    return {wfun}(s->warg, s->wres, s->wiw, s->wwork, 0);
}}

static int model_eval(smcgen_model *s, long k, double start) {{
    int j, i;
    double h = s->dt / {K};
    double kk = (double)(k * {K});
    (void)start;
    for (j = 0; j < {K}; ++j) {{
        if (model_w(s, (kk + (double)j) * h, s->w + (2 * j) * {m})) return 1;
        if (model_w(s, (kk + (double)j + 0.5) * h, s->w + (2 * j + 1) * {m})) return 1;
    }}
    if (model_w(s, (kk + {K}.0) * h, s->w + {2 * K * m})) return 1;
    for (i = 0; i < {n}; ++i) s->nz[i] = smcgen_noise(k, i);
    s->arg[0] = s->x;
    s->arg[1] = s->xc;
    s->arg[2] = s->p;
    s->arg[3] = s->w;
    s->arg[4] = s->nz;
    s->arg[5] = &s->dt;
{ref_arg}{lim_arg}    s->res[0] = s->x_next;
    s->res[1] = s->xc_next;
    s->res[2] = s->log;
    if ({step}(s->arg, s->res, s->iw, s->work, 0)) return 1;
    for (i = 0; i < {nlog}; ++i) {{
        if (!(s->log[i] == s->log[i])) return 1;
    }}
    return 0;
}}

static void model_commit(smcgen_model *s) {{
    int i;
    for (i = 0; i < {n}; ++i) s->x[i] = s->x_next[i];
    for (i = 0; i < {nc}; ++i) s->xc[i] = s->xc_next[i];
}}

static double model_get(const smcgen_model *s, fmi2ValueReference vr) {{
    if (vr < {n}u) return s->x[vr];
    if (vr < {first_param}u) return s->log[vr - {n}u];
    if (vr < {first_param + npar}u) return s->p[vr - {first_param}u];
{lim_get}    return s->dt;
}}

static int model_set(smcgen_model *s, fmi2ValueReference vr, double v) {{
    if (vr < {first_param}u) return 1;
    if (vr < {first_param + npar}u) {{ s->p[vr - {first_param}u] = v; return 0; }}
{lim_set}    if (vr == {last}u) {{ s->dt = v; return 0; }}
    return 1;
}}
"""


def _carray(name: str, values: Any, ctype: str = "double") -> str:
    vals = [("INFINITY" if v > 0 else "-INFINITY") if np.isinf(v) else repr(float(v)) for v in np.ravel(values)]
    if not vals:
        vals = ["0.0"]
    return f"static const {ctype} {name}[{len(vals)}] = {{{', '.join(vals)}}};\n"


def _guid(*parts: bytes) -> str:
    h = hashlib.sha256(b"\0".join(parts)).hexdigest()
    return "{" + f"{h[:8]}-{h[8:12]}-{h[12:16]}-{h[16:20]}-{h[20:32]}" + "}"


def _fmu_zip(ident: str, md: str, sources: dict[str, bytes], so: bytes) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:

        def add(name: str, data: bytes) -> None:
            info = zipfile.ZipInfo(name, date_time=(2020, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, data)

        add("modelDescription.xml", md.encode())
        add(f"binaries/linux64/{ident}.so", so)
        for name in sorted(sources):
            add(f"sources/{name}", sources[name])
        add("documentation/LICENSE_fmi2_headers.txt", template("fmi2/LICENSE.txt"))
    return buf.getvalue()


def _build_so(ident: str, sources: dict[str, bytes], work: Path) -> bytes:
    folder = work / ident
    folder.mkdir()
    for name, data in sources.items():
        (folder / name).write_bytes(data)
    cc = compiler_argv()
    cfiles = sorted(s for s in sources if s.endswith(".c"))
    cmd = [*cc, "-std=c99", "-O2", "-shared", "-fPIC", "-fvisibility=hidden", "-DCASADI_SYMBOL_EXPORT=", "-I.",
           *cfiles, "-lm", "-o", f"{ident}.so"]  # fmt: skip
    checked(run_bounded(cmd, folder, "cc"), f"building the FMU binary {ident}.so ({shlex.join(cmd)})")
    return (folder / f"{ident}.so").read_bytes()


def build_fmus(ex: Exported, work: Path) -> tuple[dict[str, bytes], dict[str, Any]]:
    """The controller FMU and, without a reference, the closed-loop FMU; (files, record)."""
    from smcgen import log_fields

    art, rv, st, P, p, lim = ex.art, ex.rv, ex.st, ex.P, ex.p, ex.lim
    man = art.manifest
    m = art.m
    states, inputs = list(man["states"]), list(man["inputs"])
    logs = [LOG_NAMES.get(g, g) for g in log_fields(m, st)[m:]]
    pvars = parameter_variables(man["parameters"], p)
    names = [*states, *inputs, *logs, *(v[0] for v in pvars), "dt"]
    clash = sorted({v for v in names if names.count(v) > 1})
    if clash:
        raise SpecError(f"--fmu: the FMU variable name(s) {clash} would name two variables (a state, input, log entry "
                        "or parameter): rename the state or input in the spec")  # fmt: skip
    limvars = []
    if lim is not None:
        limvars = [(f"scenario.u_max[{i + 1}]", lim[i], "actuator limit u_max (INF: none)") for i in range(m)]
        limvars += [(f"scenario.du_max[{i + 1}]", lim[m + i], "rate limit du_max (INF: none)") for i in range(m)]
    b = _Fmus(art, rv, st, P, p, lim, ex.meta, work, states, inputs, logs, pvars, limvars,
              {h: template(f"fmi2/{h}") for h in FMI_HEADERS})  # fmt: skip
    produced: dict[str, bytes] = {}
    record: dict[str, Any] = {"fmi_version": "2.0", "kind": "co-simulation", "files": []}
    produced[f"{P}.fmu"], record["controller"] = _controller_fmu(b, ex.files)
    record["files"].append(f"{P}.fmu")
    ident = f"{P}_closed_loop"
    produced[f"{ident}.fmu"], loop = _loop_fmu(b, ident)
    record["files"].append(f"{ident}.fmu")
    record["closed_loop"] = loop
    return produced, record


@dataclasses.dataclass(frozen=True)
class _Fmus:
    """What both FMUs are built from: the export (artifacts, resolved values, structure, prefix P, p, the
    limits, export.json's meta), the work folder, the names of the variables and the FMI headers."""

    art: Any
    rv: Any
    st: Any
    P: str
    p: np.ndarray[Any, Any]
    lim: np.ndarray[Any, Any] | None
    meta: dict[str, Any]
    work: Path
    states: list[str]
    inputs: list[str]
    logs: list[str]
    pvars: list[tuple[str, int, float, str]]
    limvars: list[tuple[str, Any, str]]
    headers: dict[str, bytes]

    @property
    def dt(self) -> float:
        return float(self.rv.scenario.dt)

    @property
    def nlim(self) -> int:
        return 0 if self.lim is None else 2 * self.art.m

    def params(self) -> list[dict[str, Any]]:
        """The parameters of both FMUs: the entries of p, the actuator limits, dt."""
        out = [
            {
                "name": nm,
                "description": d,
                "causality": "parameter",
                "variability": "tunable",
                "initial": "exact",
                "start": v,
            }
            for nm, _, v, d in self.pvars
        ]
        out += [
            {
                "name": nm,
                "description": d,
                "causality": "parameter",
                "variability": "tunable",
                "initial": "exact",
                "start": v,
            }
            for nm, v, d in self.limvars
        ]
        dt = self.dt
        out.append({"name": "dt", "description": "sample time [s]: the only communication step accepted",
                    "causality": "parameter", "variability": "fixed", "initial": "exact", "start": dt})  # fmt: skip
        return out

    def outputs(self) -> list[dict[str, Any]]:
        """The controller's outputs in both FMUs: u, then the log."""
        out = [{"name": u, "description": "control input u_k" + (" (applied)" if self.lim is not None else ""),
                "causality": "output", "variability": "discrete"} for u in self.inputs]  # fmt: skip
        out += [{"name": g, "description": f"log: {g}", "causality": "output", "variability": "discrete"}
                for g in self.logs]  # fmt: skip
        return out


def _controller_fmu(b: _Fmus, files: dict[str, bytes]) -> tuple[bytes, dict[str, Any]]:
    """The controller FMU on the exported API (P.h) and its entry of export.json."""
    from smcgen import __version__, log_fields

    art, P, dt = b.art, b.P, b.dt
    n, m = art.n, art.m
    x0 = np.asarray(b.rv.scenario.x0, float)
    variables = [
        {"name": s, "description": f"measured state {s} (y_k)", "causality": "input", "variability": "continuous",
         "start": float(x0[i])}
        for i, s in enumerate(b.states)
    ]  # fmt: skip
    variables += b.outputs() + b.params()
    ctrl_files = {k: v for k, v in files.items() if k != "example_main.c"}
    guid = _guid(b"controller", *[ctrl_files[k] for k in sorted(ctrl_files)], repr(variables).encode())
    n_log = len(log_fields(m, b.st))
    model = _controller_model(P, n, m, n_log, len(b.p), b.nlim, b.rv.tracks, x0, dt)
    wrapper = (
        f"/* fmu.c: the FMI 2.0 co-simulation interface of {P} (smcgen export --fmu; see export_fmu.py) */\n"
        '#include <math.h>\n#include <string.h>\n#include "fmi2Functions.h"\n'
        f'#include "{P}.h"\n\n#define SMCGEN_GUID "{guid}"\n'
        f"#define SMCGEN_NVR {len(variables)}u\n#define SMCGEN_FIRST_COMPUTED {n}u\n"
        f"#define SMCGEN_FIRST_PARAMETER {n + m + len(b.logs)}u\n#define SMCGEN_HOLD 1\n" + model + _COMMON
    )
    srcs = {**ctrl_files, **b.headers, "fmu.c": wrapper.encode()}
    md = _model_description(
        P, f"the {b.meta['law']} controller of {art.name}, sample time dt (smcgen export --fmu)", guid, __version__,
        variables, sorted(s for s in srcs if s.endswith(".c")), dt, float(b.rv.scenario.t_final),
    )  # fmt: skip
    so = _build_so(P, srcs, b.work)
    return _fmu_zip(P, md, srcs, so), {
        "file": f"{P}.fmu",
        "model_identifier": P,
        "inputs": b.states,
        "outputs": b.inputs + b.logs,
        "parameters": [v["name"] for v in b.params()],
        "step_size": dt,
        "semantics": "u_k and the log are evaluated at fmi2GetReal from the inputs set for t_k (the controller state "
        "not advanced); fmi2DoStep(t_k, dt) advances the controller state; t_k = startTime + k dt",
    }


def _noise_code(sc: Any, n: int, dt: float) -> str:
    """C for the scenario's measurement noise n_k: its draws as a table (a function of 0 without noise)."""
    from smcgen import band_limited_noise

    if sc.noise is None:
        return "static double smcgen_noise(long k, int i) { (void)k; (void)i; return 0.0; }\n"
    N = int(sc.steps)
    r = round(sc.noise.sample_time / dt)
    nz = band_limited_noise(N, n, dt, sc.noise.power, sc.noise.sample_time, sc.noise.seed)[::r]
    return _carray("smcgen_draws", nz) + (
        f"static double smcgen_noise(long k, int i) {{\n    long d = k / {r};\n"
        f"    return d < {len(nz)} ? smcgen_draws[d * {n} + i] : 0.0;\n}}\n"
    )


def _loop_fmu(b: _Fmus, ident: str) -> tuple[bytes, dict[str, Any]]:
    """The closed-loop FMU on the simulator's step function and its entry of export.json."""
    from smcgen import __version__, build_step
    from smcgen import law_log_fields as base_log

    art, rv, P, p, lim, dt = b.art, b.rv, b.P, b.p, b.lim, b.dt
    man, sc = art.manifest, rv.scenario
    n, m = art.n, art.m
    x0 = np.asarray(sc.x0, float)
    K = int(sc.plant_substeps)
    # the controller's structure, with the plant's sub-steps and the plant that is not the model (CONTRACT.md 5.8)
    st = dataclasses.replace(b.st, substeps=K, true_plant=rv.p_true is not None, delay=int(sc.delay),
                             actuator=sc.actuator_tau is not None)  # fmt: skip
    step = man.deserialize(man["laws"][st.function]["step"]) if st.base else build_step(man, st)
    step_name = step.name()
    wname = art.scenario(sc.name)["function"]
    wfn = man.deserialize(wname)
    cg = ca.CodeGenerator("loop_casadi.c", {"casadi_int": "long long int", "casadi_real": "double", "static_aux": True})
    cg.add(step)
    cg.add(wfn)
    rfn = man.deserialize(rv.reference["function"]) if st.track else None
    if rfn is not None:
        cg.add(rfn)
    cg.generate(str(b.work) + "/")
    loop_c = (b.work / "loop_casadi.c").read_bytes()
    noise = _noise_code(sc, n, dt)
    nlog = step.size1_out(2)
    xc0 = np.asarray(files_xc0(rv, st, m), float)
    lvars = [
        {"name": s, "description": f"plant state {s} (x_k)", "causality": "output", "variability": "discrete"}
        for s in b.states
    ]
    true_vars, tau_vars = _plant_variables(man["parameters"], rv, st, m)
    lparams = b.params()
    lvars += b.outputs() + lparams[:-1] + true_vars + tau_vars + lparams[-1:]
    guid2 = _guid(b"closed loop", loop_c, repr(lvars).encode(), noise.encode())
    wrapper2 = (
        f"/* fmu_loop.c: the closed loop of {P} (plant, disturbance, noise, controller) as an FMI 2.0 co-simulation "
        "FMU (smcgen export --fmu; see export_fmu.py) */\n"
        '#include <math.h>\n#include <string.h>\n#include "fmi2Functions.h"\n\n'
        f'#define SMCGEN_GUID "{guid2}"\n#define SMCGEN_NVR {len(lvars)}u\n#define SMCGEN_FIRST_COMPUTED {n}u\n'
        f"#define SMCGEN_FIRST_PARAMETER {n + nlog}u\n#define SMCGEN_HOLD 0\n"
        + _carray("smcgen_x0", x0)
        + _carray("smcgen_xc0", xc0)
        + _carray("smcgen_p0", p)
        + _carray("smcgen_lim0", [] if lim is None else lim)
        + (_carray("smcgen_pt0", rv.p_true) if st.true_plant else "")
        + (_carray("smcgen_tau0", sc.actuator_tau) if st.actuator else "")
        + f"static const double smcgen_dt0 = {dt!r};\n"
        + noise
        + _loop_model(
            step_name,
            wname,
            n,
            m,
            step.size1_in(1),
            nlog,
            len(p),
            b.nlim,
            len(rv.theta),
            K,
            (step.sz_arg(), step.sz_res(), step.sz_iw(), step.sz_w()),
            (wfn.sz_arg(), wfn.sz_res(), wfn.sz_iw(), wfn.sz_w()),
            None if rfn is None else rfn.name(),
            (1, 1, 0, 0) if rfn is None else (rfn.sz_arg(), rfn.sz_res(), rfn.sz_iw(), rfn.sz_w()),
            len(p) if st.true_plant else 0,
            len(true_vars),
            m if st.actuator else 0,
        )
        + _COMMON
    )
    srcs2 = {"loop_casadi.c": loop_c, **b.headers, "fmu_loop.c": wrapper2.encode()}
    md2 = _model_description(
        ident, f"plant and {b.meta['law']} controller of {art.name}, scenario {sc.name!r} (smcgen export --fmu)",
        guid2, __version__, lvars, ["fmu_loop.c", "loop_casadi.c"], dt, float(sc.t_final),
    )  # fmt: skip
    so2 = _build_so(ident, srcs2, b.work)
    loop: dict[str, Any] = {
        "file": f"{ident}.fmu",
        "model_identifier": ident,
        "scenario": sc.name,
        "outputs": b.states + b.inputs + b.logs,
        "built_from": step_name,
        "noise": sc.noise is not None,
        "base_log_fields": base_log(m),
    }
    if st.mismatch:
        loop["plant"] = {
            "true_plant": dict(sc.true_plant),
            "delay": int(sc.delay),
            "actuator_tau": None if sc.actuator_tau is None else list(sc.actuator_tau),
            "parameters": [v["name"] for v in true_vars + tau_vars],
        }
    return _fmu_zip(ident, md2, srcs2, so2), loop


def _plant_variables(
    table: list[dict[str, Any]], rv: Any, st: Any, m: int
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The closed-loop FMU's parameters of the plant that is not the model (CONTRACT.md 5.8): with a true plant
    ``true_plant.<name>`` for every plant parameter (start: the simulated plant's value; ``plant.<name>`` is then
    the model's alone), with an actuator ``scenario.actuator_tau[i]``.  The delay is compiled structure."""
    true_vars: list[dict[str, Any]] = []
    if st.true_plant:
        plant = [e for e in table if e["name"].startswith("plant.")]
        if [int(e["offset"]) for e in plant] != list(range(len(plant))) or any(int(e["size"]) != 1 for e in plant):
            raise SpecError("--fmu: the plant parameters are not the first entries of p (an smcgen bug)")
        true_vars = [
            {"name": "true_plant." + e["name"][len("plant.") :], "causality": "parameter", "variability": "tunable",
             "initial": "exact", "start": float(rv.p_true[int(e["offset"])]),
             "description": f"the simulated plant's {e['name'][len('plant.') :]} (CONTRACT.md 5.8); "
             f"{e['name']} is the controller's model"}
            for e in plant
        ]  # fmt: skip
    tau_vars = []
    if st.actuator:
        tau_vars = [
            {"name": f"scenario.actuator_tau[{i + 1}]", "causality": "parameter", "variability": "tunable",
             "initial": "exact", "start": float(rv.scenario.actuator_tau[i]),
             "description": "first-order actuator time constant [s] (CONTRACT.md 5.8)"}
            for i in range(m)
        ]  # fmt: skip
    return true_vars, tau_vars


def files_xc0(rv: Any, st: Any, m: int) -> np.ndarray:
    """The step's initial controller state (with limits: ubar_{-1} = 0 after the law's)."""
    from smcgen import initial_state

    return initial_state(st, rv.xc0, m)
