"""Export targets of ``smcgen export`` (CONTRACT.md 5.12): single precision, the Cortex-M4F self-test
under QEMU, and the closed loop of a single-precision controller on the host.

Single precision
    CasADi's code generator writes ``casadi_real`` as ``float`` (its ``casadi_real`` option) but
    keeps double literals (``1.5000000000000000e+00``) and the double functions of ``<math.h>``
    (``sin``, ``pow``, ``fabs``, ...).  :func:`single_precision` rewrites both: every floating
    literal gets an ``f`` suffix (the compiler rounds the printed 17 digits to the nearest float)
    and every call of a C99 math function becomes its ``f`` variant (``powf``).  The rewrite is
    checked, not trusted: the exported files are compiled with ``-Wdouble-promotion -Werror``
    (a double left anywhere is a compile error), on the host and for the Cortex-M4F.

Cortex-M4F (``--target cortex-m4``)
    ``arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -O2`` with
    newlib; the startup (vector table, .data copy, FPU on) and the linker script for the MPS2-AN386
    board (4 MB code at 0x0, 4 MB RAM at 0x20000000) are ``templates/startup.c`` and
    ``templates/mps2.ld``.  ``selftest_main.c`` holds the first samples of the scenario's
    measurements y_k = x_k + n_k and the u_k that ``simulate`` computed as constant tables,
    replays them through ``P_step`` and prints ``max_abs_u_error=<number>``;
    it runs under ``qemu-system-arm -machine mps2-an386 -semihosting -icount shift=6``.
    Per-step cost: QEMU's ``-icount`` advances the virtual clock by 2^6 ns per guest instruction,
    so the SysTick counter (25 MHz on this board) counts 1.6 ticks per executed instruction; the
    self-test calibrates the ratio with a loop of a known instruction count, reads SysTick around
    every ``P_step`` call and reports executed instructions (max and mean).  These are
    instructions, not cycles: a real Cortex-M4 takes about one cycle per instruction plus
    flash wait states, 14 cycles per float division or square root and many for the software
    double routines (``__aeabi_dmul`` ...), which the instruction count does include.
    Memory: ``arm-none-eabi-size`` of a minimal image (startup, the controller, one static
    ``P_t``, a loop calling ``P_step``; no printf, no semihosting) linked with
    ``--gc-sections``: .text (code and constants, libm and libgcc routines included), .data,
    .bss.  Stack: the worst path from ``P_step`` through the call graph GCC writes with
    ``-fstack-usage -fcallgraph-info=su`` (library routines, which it cannot see, not counted:
    they are listed) and, measured, the high-water mark of a painted stack below the self-test's
    ``main`` over the replayed samples (library routines included); ``stack_bytes`` is the larger.

Every external process runs in its own process group with a timeout and is killed with its
children when the timeout passes (:func:`run_bounded`).
"""

from __future__ import annotations

import math
import os
import re
import shlex
import shutil
import signal
import subprocess
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from smcgen import SmcgenIOError

__all__ = [
    "ARM_FLAGS",
    "FMU_MISRA_EXCEPTIONS",
    "MISRA_EXCEPTIONS",
    "SELFTEST_SAMPLES",
    "SINGLE_U_TOLERANCE",
    "Exported",
    "check_single",
    "checked",
    "compiler_argv",
    "cortex_m4",
    "host_closed_loop",
    "measurement_noise",
    "misra_findings",
    "run_bounded",
    "single_precision",
    "template",
]

#: the Cortex-M4F code generation flags
ARM_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-O2", "-std=c99")
#: samples of the scenario replayed by the self-test (fewer where the scenario is shorter)
SELFTEST_SAMPLES = 1000
#: the self-test's pass criterion per precision: max |u - u_simulate| / max(1, max |u_simulate|)
DOUBLE_U_TOLERANCE = 1e-9
SINGLE_U_TOLERANCE = 1e-4
#: QEMU's -icount shift: 2^6 ns of virtual time per guest instruction
ICOUNT_SHIFT = 6
#: seconds a compile or an emulator run may take
TIMEOUT = 300.0

#: C99 <math.h> functions CasADi's code generator may call, each rewritten to its float variant
_MATH = (
    "acos", "acosh", "asin", "asinh", "atan", "atan2", "atanh", "cbrt", "ceil", "copysign", "cos", "cosh",
    "erf", "erfc", "exp", "expm1", "fabs", "floor", "fmax", "fmin", "fmod", "hypot", "log", "log10",
    "log1p", "pow", "remainder", "round", "sin", "sinh", "sqrt", "tan", "tanh", "trunc",
)  # fmt: skip
_LITERAL = re.compile(r"(?<![\w.])((?:\d+\.\d*|\.\d+)(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)(?![\w.])")
_CALL = re.compile(r"\b(" + "|".join(_MATH) + r")(\s*\()")


def single_precision(code: str) -> str:
    """C written for ``casadi_real`` = float: floating literals with ``f``, math calls as their float variants."""
    code = _LITERAL.sub(lambda mt: mt.group(1) + "f", code)
    return _CALL.sub(lambda mt: mt.group(1) + "f" + mt.group(2), code)


def template(name: str) -> bytes:
    """A file of ``smcgen/apps/templates`` (package data)."""
    return resources.files("smcgen.apps").joinpath("templates", *name.split("/")).read_bytes()


def run_bounded(cmd: list[str], cwd: Path, what: str, timeout: float = TIMEOUT) -> subprocess.CompletedProcess[str]:
    """``cmd`` in its own process group, killed with its children after ``timeout`` s (exit 4, the command named)."""
    try:
        proc = subprocess.Popen(
            cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
        )
    except OSError as exc:
        raise SmcgenIOError(f"{what}: cannot run {shlex.join(cmd)}: {exc}") from None
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.communicate()
        raise SmcgenIOError(f"{what}: {shlex.join(cmd)} did not finish in {timeout:g} s") from None
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def compiler_argv() -> list[str]:
    """The host C compiler as an argument list (``$CC`` or ``cc``, split as a shell would)."""
    from smcgen import compiler_command

    try:
        return shlex.split(compiler_command()) or ["cc"]
    except ValueError:
        return ["cc"]


def measurement_noise(n: int, sc: Any) -> np.ndarray:
    """n_k, k < N, of a resolved scenario (CONTRACT.md section 3); zeros without a noise table."""
    from smcgen import band_limited_noise

    N, dt = int(sc.steps), float(sc.dt)
    if sc.noise is None:
        return np.zeros((N, n))
    return band_limited_noise(N, n, dt, sc.noise.power, sc.noise.sample_time, sc.noise.seed)


def _tool(name: str, package: str) -> str:
    path = shutil.which(name)
    if path is None:
        raise SmcgenIOError(f"{name} not found: install it (Debian: apt-get install {package})")
    return path


def checked(res: subprocess.CompletedProcess[str], what: str) -> subprocess.CompletedProcess[str]:
    if res.returncode != 0:
        tail = "\n".join((res.stderr or res.stdout).strip().splitlines()[-12:])
        raise SmcgenIOError(f"{what} failed (exit {res.returncode}): {shlex.join(res.args)}\n{tail}")
    return res


def _table(name: str, rows: np.ndarray) -> str:
    body = ",\n    ".join("{" + ", ".join(repr(float(v)) for v in row) + "}" for row in rows)
    return f"static const double {name}[{rows.shape[0]}][{rows.shape[1]}] = {{\n    {body}\n}};\n"


def _selftest_main(P: str, y: np.ndarray, u: np.ndarray, t: np.ndarray | None) -> str:
    U = P.upper()
    ns = len(y)
    call = f"{P}_step(&ctrl, (casadi_real)smcgen_t[k][0], y, u)" if t is not None else f"{P}_step(&ctrl, y, u)"
    return f"""/* selftest_main.c: replay the first {ns} measurements of the scenario through {P}_step and compare u
 * with the u that smcgen simulate computed (both tables below, in double).  Prints, by semihosting:
 *   max_abs_u_error=<number>   max |u - u_simulate| over the samples and inputs
 *   max_rel_u_error=<number>   the same divided by max(1, max |u_simulate|)
 *   ticks_max, ticks_total, ticks_calibration, ticks_overhead: SysTick counts (see export_targets.py)
 *   stack_used=<bytes>         high-water mark below main's stack pointer (painted stack)
 * Exit status 0, or 2 if {P}_step reported a failure.
 */
#include <stdint.h>
#include <stdio.h>
#include <math.h>
#include "{P}.h"

#define SMCGEN_NS {ns}
#define SMCGEN_PAINT 16384u
#define SMCGEN_SYST ((volatile uint32_t *)0xE000E010u)

{_table("smcgen_y", y)}{_table("smcgen_u", u)}{_table("smcgen_t", t.reshape(-1, 1)) if t is not None else ""}
static {P}_t ctrl;

static uint32_t smcgen_now(void) {{ return SMCGEN_SYST[2]; }}

static uint32_t smcgen_elapsed(uint32_t a, uint32_t b) {{ return (a - b) & 0xFFFFFFu; }}

__attribute__((noinline)) static uintptr_t smcgen_sp(void) {{
    uintptr_t sp;
    __asm volatile("mov %0, sp" : "=r"(sp));
    return sp;
}}

__attribute__((noinline)) static void smcgen_paint(uintptr_t top) {{
    volatile uint32_t *q = (volatile uint32_t *)(top - SMCGEN_PAINT);
    while ((uintptr_t)q < top - 256u) *q++ = 0xA5A5A5A5u;
}}

static uint32_t smcgen_used(uintptr_t top) {{
    const volatile uint32_t *q = (const volatile uint32_t *)(top - SMCGEN_PAINT);
    while ((uintptr_t)q < top - 256u && *q == 0xA5A5A5A5u) ++q;
    return (uint32_t)(top - (uintptr_t)q);
}}

int main(void) {{
    casadi_real y[{U}_N], u[{U}_M];
    double err = 0.0, umax = 0.0;
    uint32_t a, b, tick, tmax = 0, cal, overhead;
    uint64_t total = 0;
    uintptr_t top;
    int k, i;
    SMCGEN_SYST[1] = 0xFFFFFFu;
    SMCGEN_SYST[2] = 0u;
    SMCGEN_SYST[0] = 5u;  /* enabled, processor clock, no interrupt */
    a = smcgen_now();
    b = smcgen_now();
    overhead = smcgen_elapsed(a, b);
    a = smcgen_now();
    __asm volatile("mov r0, %0\\n1: nop\\n subs r0, r0, #1\\n bne 1b\\n" :: "r"(10000) : "r0", "cc");
    b = smcgen_now();
    cal = smcgen_elapsed(a, b);  /* 30000 instructions (+2) */
    top = smcgen_sp();
    smcgen_paint(top);
    {P}_init(&ctrl);
    for (k = 0; k < SMCGEN_NS; ++k) {{
        for (i = 0; i < {U}_N; ++i) y[i] = (casadi_real)smcgen_y[k][i];
        a = smcgen_now();
        if ({call}) return 2;
        b = smcgen_now();
        tick = smcgen_elapsed(a, b);
        total += tick;
        if (tick > tmax) tmax = tick;
        for (i = 0; i < {U}_M; ++i) {{
            double d = fabs((double)u[i] - smcgen_u[k][i]);
            if (!(d <= err)) err = d;  /* a NaN is the largest error */
            if (fabs(smcgen_u[k][i]) > umax) umax = fabs(smcgen_u[k][i]);
        }}
    }}
    printf("stack_used=%lu\\n", (unsigned long)smcgen_used(top));
    printf("max_abs_u_error=%.17g\\n", err);
    printf("max_rel_u_error=%.17g\\n", err / (umax > 1.0 ? umax : 1.0));
    printf("samples=%d\\n", SMCGEN_NS);
    printf("ticks_max=%lu\\nticks_total=%llu\\nticks_calibration=%lu\\nticks_overhead=%lu\\n", (unsigned long)tmax,
           (unsigned long long)total, (unsigned long)cal, (unsigned long)overhead);
    return 0;
}}
"""


def _probe_main(P: str, track: bool) -> str:
    U = P.upper()
    call = f"{P}_step(&ctrl, t, y, u)" if track else f"{P}_step(&ctrl, y, u)"
    return f"""/* probe_main.c: the smallest program that runs the controller (for its flash and RAM figures) */
#include "{P}.h"

static {P}_t ctrl;
volatile casadi_real smcgen_in[{U}_N + 1];
volatile casadi_real smcgen_out[{U}_M];

int main(void);
void _start(void);
void _start(void) {{
    (void)main();
    for (;;) {{
    }}
}}

int main(void) {{
    casadi_real y[{U}_N], u[{U}_M], t;
    int i;
    {P}_init(&ctrl);
    for (;;) {{
        for (i = 0; i < {U}_N; ++i) y[i] = smcgen_in[i];
        t = smcgen_in[{U}_N];
        (void)t;
        if ({call}) return 1;
        for (i = 0; i < {U}_M; ++i) smcgen_out[i] = u[i];
    }}
}}
"""


def _sizes(size_tool: str, elf: Path) -> dict[str, int]:
    res = checked(run_bounded([size_tool, "-B", str(elf)], elf.parent, "arm-none-eabi-size"), "arm-none-eabi-size")
    text, data, bss = (int(v) for v in res.stdout.splitlines()[1].split()[:3])
    return {"text_bytes": text, "data_bytes": data, "bss_bytes": bss}


_NODE = re.compile(r'node: \{ title: "([^"]+)" label: "[^"]*?\\n[^"]*?(?:\\n(\d+) bytes \((static|dynamic)[^)]*\))?"')
_EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')


def static_stack(ci_files: list[Path], root: str) -> tuple[int, list[str], list[str]]:
    """The worst stack from ``root`` through GCC's call graph (``-fcallgraph-info=su``).

    Returns the bytes, the path and the callees it cannot see (library routines)."""
    own: dict[str, int] = {}
    edges: dict[str, set[str]] = {}
    for f in ci_files:
        text = f.read_text()
        for name, size, _kind in _NODE.findall(text):
            if size:
                own[name] = max(own.get(name, 0), int(size))
        for a, b in _EDGE.findall(text):
            edges.setdefault(a, set()).add(b)
    memo: dict[str, tuple[int, list[str]]] = {}
    external: set[str] = set()

    def worst(fn: str, seen: frozenset[str]) -> tuple[int, list[str]]:
        if fn in memo:
            return memo[fn]
        if fn not in own:
            external.add(fn)
            return 0, []
        best: tuple[int, list[str]] = (0, [])
        for callee in sorted(edges.get(fn, ())):
            if callee in seen:
                continue  # recursion: the generated code has none
            best = max(best, worst(callee, seen | {callee}), key=lambda r: r[0])
        memo[fn] = (own[fn] + best[0], [fn, *best[1]])
        return memo[fn]

    total, path = worst(root, frozenset({root}))
    return total, path, sorted(external)


def cortex_m4(  # noqa: PLR0913  called once: the C files, prefix, precision, replayed y, u, t, two folders
    files: dict[str, bytes],
    P: str,
    precision: str,
    y: np.ndarray,
    u: np.ndarray,
    t: np.ndarray | None,
    work: Path,
    dest: Path | None = None,
) -> tuple[dict[str, bytes], dict[str, Any]]:
    """Cross-compile the exported controller, run the self-test under QEMU; the files to add and the record.

    ``dest``: the export folder the ELF is written to (the recorded self-test command names the ELF
    there by its absolute path, so that it runs from any folder).

    ``files``: the exported C (name -> bytes); ``y``, ``u``: the replayed measurements and simulate's
    u (``t``: the sample times, with a reference).  Raises SmcgenIOError where a tool is missing,
    a build fails or the self-test does not pass (the tolerance of the precision).
    """
    gcc = _tool("arm-none-eabi-gcc", "gcc-arm-none-eabi libnewlib-arm-none-eabi")
    size_tool = _tool("arm-none-eabi-size", "gcc-arm-none-eabi")
    qemu = _tool("qemu-system-arm", "qemu-system-arm")
    added = {
        "startup.c": template("startup.c"),
        "mps2.ld": template("mps2.ld"),
        "selftest_main.c": _selftest_main(P, y, u, t).encode(),
        "probe_main.c": _probe_main(P, t is not None).encode(),
    }
    for name, data in {**files, **added}.items():
        (work / name).write_bytes(data)
    strict = ["-Wall", "-Wextra", "-Werror", "-Wno-unused-parameter"]
    if precision == "single":
        strict += ["-Wdouble-promotion"]
    ctrl_src = [f"{P}.c", f"{P}_casadi.c"]
    elf = f"{P}_cortex-m4.elf"
    # the controller itself: strict, with the stack figures
    for src in ctrl_src:
        cmd = [gcc, *ARM_FLAGS, *strict, "-ffunction-sections", "-fdata-sections", "-fstack-usage",
               "-fcallgraph-info=su", "-c", src, "-o", src[:-2] + ".o"]  # fmt: skip
        checked(run_bounded(cmd, work, "arm-none-eabi-gcc"), f"cross-compiling {src}")
    link = [gcc, *ARM_FLAGS, "-Wl,--gc-sections", "-T", "mps2.ld"]
    objs = [s[:-2] + ".o" for s in ctrl_src]
    selftest = [*link, "--specs=rdimon.specs", "startup.c", "selftest_main.c", *objs, "-lm", "-o", elf]
    checked(run_bounded(selftest, work, "arm-none-eabi-gcc"), "linking the self-test")
    probe = [*link, "-ffunction-sections", "-fdata-sections", "-nostartfiles", "--specs=nano.specs",
             "--specs=nosys.specs", "startup.c", "probe_main.c", *objs, "-lm", "-o", "probe.elf"]  # fmt: skip
    checked(run_bounded(probe, work, "arm-none-eabi-gcc"), "linking the size probe")
    sizes = _sizes(size_tool, work / "probe.elf")
    objects = [_sizes(size_tool, work / o) for o in objs]
    run = [qemu, "-machine", "mps2-an386", "-nographic", "-monitor", "none", "-serial", "none", "-semihosting",
           "-icount", f"shift={ICOUNT_SHIFT}", "-kernel", elf]  # fmt: skip
    res = checked(run_bounded(run, work, "qemu-system-arm", timeout=120.0), "the Cortex-M4 self-test under QEMU")
    got = dict(line.split("=", 1) for line in res.stdout.splitlines() if "=" in line)
    try:
        err, rel = float(got["max_abs_u_error"]), float(got["max_rel_u_error"])
        tmax, total = int(got["ticks_max"]), int(got["ticks_total"])
        cal, over, used = int(got["ticks_calibration"]), int(got["ticks_overhead"]), int(got["stack_used"])
    except (KeyError, ValueError):
        raise SmcgenIOError(f"the Cortex-M4 self-test printed no result: {res.stdout.strip()[-400:]!r}") from None
    ratio = cal / 30002.0  # SysTick ticks per instruction
    tol = SINGLE_U_TOLERANCE if precision == "single" else DOUBLE_U_TOLERANCE
    st_bytes, st_path, st_ext = static_stack(sorted(work.glob("*.ci")), f"{P}_step")
    passed = bool(math.isfinite(rel) and rel <= tol)
    record = {
        "precision": precision,
        **sizes,
        "sizes_what": "arm-none-eabi-size -B of a minimal image linked with --gc-sections (probe_main.c): the "
        "controller, one static struct, the libm/libgcc routines it calls, the vector table and reset handler",
        "controller_objects": dict(zip(objs, objects, strict=True)),
        "stack_bytes": max(st_bytes, used),
        "stack": {
            "static_bytes": st_bytes,
            "static_path": st_path,
            "static_not_counted": st_ext,
            "static_method": "-fstack-usage -fcallgraph-info=su: the worst path from P_step",
            "measured_bytes": used,
            "measured_method": "painted stack below the self-test's main, high-water mark over the replayed samples",
        },
        "per_step": {
            "counted": "guest instructions executed by one P_step call (QEMU -icount, read through SysTick)",
            "method": f"qemu-system-arm -icount shift={ICOUNT_SHIFT}: {ratio:.4f} SysTick ticks per instruction, "
            "calibrated with a loop of 30002 instructions; the count of an empty measurement subtracted",
            "instructions_max": round((tmax - over) / ratio),
            "instructions_mean": round((total / len(y) - over) / ratio, 1),
            "samples": len(y),
        },
        "selftest": {
            "samples": len(y),
            "max_abs_u_error": err,
            "max_rel_u_error": rel,
            "tolerance_rel": tol,
            "passed": passed,
        },
        "build_command": shlex.join([Path(c).name if c == gcc else c for c in selftest]),
        "selftest_command": shlex.join(
            [Path(qemu).name, *run[1:-1], str((dest / elf).resolve()) if dest is not None else elf]
        ),
    }
    if not passed:
        raise SmcgenIOError(
            f"the Cortex-M4 self-test failed: max |u - u_simulate| / max(1, |u|) = {rel:.3g} > {tol:g} "
            f"over {len(y)} samples ({shlex.join(run)} in {work})"
        )
    added[elf] = (work / elf).read_bytes()
    del added["probe_main.c"]
    return added, record


# ---------------------------------------------------------------------------------------------- host


def _closed_loop_main(  # noqa: PLR0913  each argument a name or size in the closed loop's C main
    P: str,
    plant: str,
    n: int,
    m: int,
    w_width: int,
    track: bool,
    sz: tuple[int, ...],
    delay: int = 0,
    actuator: bool = False,
) -> str:
    call = f"{P}_step(&ctrl, (casadi_real)((double)k * dt), yc, uc)" if track else f"{P}_step(&ctrl, yc, uc)"
    mismatch = delay > 0 or actuator
    if not mismatch:
        io_doc, decl, read_tau, setup, to_plant, plant_args, after = (
            "", "", "", "", "", f"""        arg[0] = x + k * {n};
        arg[1] = un;""", "")  # fmt: skip
        res0 = f"        res[0] = x + (k + 1) * {n};"
    else:  # CONTRACT.md 5.8: the delay line of ubar and the actuator state, integrated with x
        io_doc = (
            f"\n * CONTRACT.md 5.8: the plant receives v_k = ubar_(k-{delay}) (0 before)"
            + (f"; a first-order actuator a' = (v - a) / tau drives it (a_0 = 0, tau: {m} more doubles after p, "
               "integrated with x in the same RK4)" if actuator else "")
            + "; p is the true plant's."
        )  # fmt: skip
        decl = f"\n    double v[{m}], xa[{n + m if actuator else n}], xa_next[{n + m if actuator else n}];"
        read_tau = ""
        if delay:
            decl += f"\n    double line[{delay * m}];"
        if actuator:
            decl += f"\n    double tau[{m}];"
            read_tau = f"\n    if (fread(tau, sizeof(double), {m}, stdin) != {m}) return 1;"
        setup = "".join(
            [
                f"\n    for (i = 0; i < {delay * m}; ++i) line[i] = 0.0;" if delay else "",
                f"\n    for (i = 0; i < {m}; ++i) xa[{n} + i] = 0.0;" if actuator else "",
            ]
        )
        shift = (
            f"""
        /* the delay line, newest first: v_k = ubar_(k-{delay}), then the line shifts by one sample */
        for (i = 0; i < {m}; ++i) v[i] = line[{(delay - 1) * m} + i];
        for (i = {delay * m - 1}; i >= {m}; --i) line[i] = line[i - {m}];
        for (i = 0; i < {m}; ++i) line[i] = un[i];"""
            if delay
            else f"\n        for (i = 0; i < {m}; ++i) v[i] = un[i];"
        )
        to_plant = shift + f"\n        for (i = 0; i < {n}; ++i) xa[i] = x[k * {n} + i];"
        plant_args = """        arg[0] = xa;
        arg[1] = v;"""
        res0 = "        res[0] = xa_next;"
        after = f"\n        for (i = 0; i < {n}; ++i) x[(k + 1) * {n} + i] = xa_next[i];" + (
            f"\n        for (i = 0; i < {m}; ++i) xa[{n} + i] = xa_next[{n} + i];" if actuator else "")  # fmt: skip
    tau_arg = "\n        arg[5] = tau;" if actuator else ""
    return f"""/* closed_loop_main.c: the exported controller (its precision) on the plant in double.
 * stdin (binary, doubles): N, then N rows of [w ({w_width}), nz ({n})], then x0 ({n}), then the plant's p.
 * stdout (binary, doubles): x_0..x_N ({n} each), then u_0..u_N-1 ({m} each).  Exit 2: the controller failed.{io_doc} */
#include <stdio.h>
#include <stdlib.h>
#include "{P}.h"

/* the plant step, generated in double (its own file, its own casadi_real) */
int {plant}(const double **arg, double **res, long long int *iw, double *w, int mem);

static {P}_t ctrl;

int main(void) {{
    double nd, dt, *in, *x, *u, *p, y[{n}], un[{m}];{decl}
    const double *arg[{sz[0]}];
    double *res[{sz[1]}];
    long long int iw[{sz[2] + 1}];
    double w[{sz[3] + 1}];
    casadi_real yc[{n}], uc[{m}];
    long k, N, np;
    int i;
    if (fread(&nd, sizeof nd, 1, stdin) != 1) return 1;
    N = (long)nd;
    if (fread(&nd, sizeof nd, 1, stdin) != 1) return 1;
    np = (long)nd;
    if (fread(&dt, sizeof dt, 1, stdin) != 1) return 1;
    in = malloc(sizeof(double) * (size_t)(N * ({w_width} + {n})));
    x = malloc(sizeof(double) * (size_t)((N + 1) * {n}));
    u = malloc(sizeof(double) * (size_t)(N * {m}));
    p = malloc(sizeof(double) * (size_t)np);
    if (!in || !x || !u || !p) return 1;
    if (fread(in, sizeof(double), (size_t)(N * ({w_width} + {n})), stdin) != (size_t)(N * ({w_width} + {n}))) return 1;
    if (fread(x, sizeof(double), {n}, stdin) != {n}) return 1;
    if (fread(p, sizeof(double), (size_t)np, stdin) != (size_t)np) return 1;{read_tau}
    {P}_init(&ctrl);{setup}
    for (k = 0; k < N; ++k) {{
        const double *row = in + k * ({w_width} + {n});
        for (i = 0; i < {n}; ++i) {{
            y[i] = x[k * {n} + i] + row[{w_width} + i];
            yc[i] = (casadi_real)y[i];
        }}
        if ({call}) return 2;
        for (i = 0; i < {m}; ++i) un[i] = u[k * {m} + i] = (double)uc[i];{to_plant}
{plant_args}
        arg[2] = row;
        arg[3] = p;
        arg[4] = &dt;{tau_arg}
{res0}
        if ({plant}(arg, res, iw, w, 0)) return 2;{after}
    }}
    fwrite(x, sizeof(double), (size_t)((N + 1) * {n}), stdout);
    fwrite(u, sizeof(double), (size_t)(N * {m}), stdout);
    return 0;
}}
"""


def plant_function(man: Any, K: int, actuator: bool = False) -> Any:
    """``<name>_plant_K<K>(x, u, w[(2K+1) m], p, dt) -> x_next``: section 3's step 4 (5.5 with K sub-steps).

    With ``actuator`` (CONTRACT.md 5.8) ``<name>_plant_K<K>_act(xa[n + m], v, w, p, dt, tau[m]) -> xa_next``:
    the state is [x; a] and d/dt [x; a] = [rhs(x, a, w, p); (v - a) / tau], v held, as :mod:`smcgen.engines.steps`
    writes it.
    """
    import casadi as ca

    from smcgen import rk4, rk4_actuated

    n, m = man.n, man.m
    rhs = man.deserialize(f"{man.name}_rhs")
    npar = rhs.size1_in(3)
    x, u, w, p, dt = (
        ca.SX.sym("x", n + m if actuator else n),
        ca.SX.sym("u", m),
        ca.SX.sym("w", (2 * K + 1) * m),
        ca.SX.sym("p", npar),
        ca.SX.sym("dt"),
    )
    tau = ca.SX.sym("tau", m)
    h = dt / K
    xk = x
    for j in range(K):
        w0, wh, w1 = (w[(2 * j + c) * m : (2 * j + c + 1) * m] for c in range(3))
        if actuator:
            xk = rk4_actuated(rhs, xk, u, w0, wh, w1, p, h, tau, n)
        else:  # section 3, step 4, as smcgen.engines.steps writes it
            xk = rk4(rhs, xk, u, w0, wh, w1, p, h)
    if actuator:
        return ca.Function(f"{man.name}_plant_K{K}_act", [x, u, w, p, dt, tau], [xk],
                           ["xa", "v", "w", "p", "dt", "tau"], ["xa_next"])  # fmt: skip
    return ca.Function(f"{man.name}_plant_K{K}", [x, u, w, p, dt], [xk], ["x", "u", "w", "p", "dt"], ["x_next"])


def host_closed_loop(  # noqa: PLR0913  the C files and every input of a closed loop, as the tests call it too
    files: dict[str, bytes],
    P: str,
    man: Any,
    K: int,
    W: np.ndarray,
    NZ: np.ndarray,
    x0: np.ndarray,
    p: np.ndarray,
    dt: float,
    track: bool,
    work: Path,
    *,
    p_true: np.ndarray | None = None,
    delay: int = 0,
    actuator_tau: Any = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The exported controller (as written, its precision) in closed loop with the plant in double, on the host.

    ``W``: the disturbance at the stage times (N, (2K+1) m) as :mod:`smcgen.engines.fused` computes it; ``NZ``
    the noise (N, n).  The plant that is not the model (CONTRACT.md 5.8): ``p_true`` the simulated plant's
    parameter vector (default ``p``: the model), ``delay`` whole samples of the applied input, ``actuator_tau``
    the first-order actuator's time constants (m values; None: no actuator), in the order of 5.8 (the controller's
    ubar_k, then the delay, then the actuator).  Returns X (N + 1, n) and u (N, m).
    """
    import casadi as ca

    actuator = actuator_tau is not None
    plant = plant_function(man, K, actuator)
    pname = plant.name()
    sz = (plant.sz_arg(), plant.sz_res(), plant.sz_iw(), plant.sz_w())
    cg = ca.CodeGenerator(f"{pname}.c", {"casadi_int": "long long int", "casadi_real": "double"})
    cg.add(plant)
    cg.generate(str(work) + "/")
    for name, data in files.items():
        (work / name).write_bytes(data)
    n, m, N = man.n, man.m, len(W)
    (work / "closed_loop_main.c").write_text(
        _closed_loop_main(P, pname, n, m, W.shape[1], track, sz, int(delay), actuator)
    )
    cc = compiler_argv()
    cmd = [*cc, "-std=c99", "-O2", f"{P}.c", f"{P}_casadi.c", f"{pname}.c", "closed_loop_main.c", "-lm", "-o", "loop"]
    checked(run_bounded(cmd, work, "cc"), "compiling the host closed loop")
    pp = np.asarray(p if p_true is None else p_true, float)
    tail = [np.asarray(actuator_tau, float).reshape(-1)] if actuator else []
    blob = np.concatenate([[N, len(pp), dt], np.column_stack([W, NZ]).ravel(), x0, pp, *tail]).astype("<f8").tobytes()
    proc = subprocess.Popen([str(work / "loop")], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)  # fmt: skip
    try:
        stdout, _ = proc.communicate(input=blob, timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()
        raise SmcgenIOError(f"the host closed loop ({work / 'loop'}) did not finish in {TIMEOUT:g} s") from None
    if proc.returncode != 0:
        raise SmcgenIOError(f"the host closed loop failed (exit {proc.returncode}) in {work}")
    out = np.frombuffer(stdout, "<f8")
    X = out[: (N + 1) * n].reshape(N + 1, n)
    return X, out[(N + 1) * n :].reshape(N, m)


def settled(E: np.ndarray) -> bool:
    """A simple criterion of this module (CONTRACT.md 5.9's defaults): every state's |error| stays within 5 % of
    its peak |error| over the run during the last 10 % of the horizon."""
    E = np.abs(np.asarray(E, float))
    if not np.all(np.isfinite(E)):
        return False
    peak = E.max(axis=0)
    tail = E[len(E) - max(1, len(E) // 10) :]
    return bool(np.all(tail <= 0.05 * peak + 1e-300))


def check_single(  # noqa: PLR0913  the double and the single run's X and u side by side, the reference, dt
    X1: np.ndarray, X2: np.ndarray, U1: np.ndarray, U2: np.ndarray, XR: np.ndarray | None, dt: float
) -> dict[str, Any]:
    """Closed loop of the single-precision controller (X2, U2) against simulate's double one (X1, U1)."""
    E1 = X1 - (0 if XR is None else XR)
    E2 = X2 - (0 if XR is None else XR)
    v1, v2 = settled(E1), settled(E2)
    iae1, iae2 = dt * float(np.abs(E1[:-1]).sum()), dt * float(np.abs(E2[:-1]).sum())
    return {
        "verdict_rule": "settled: every state's |error| within 5 % of its peak |error| over the last 10 % of the run",
        "double": {"final_state": X1[-1].tolist(), "iae": iae1, "settled": v1},
        "single": {"final_state": X2[-1].tolist(), "iae": iae2, "settled": v2},
        "same_verdict": v1 == v2,
        "max_abs_state_deviation": float(np.max(np.abs(X2 - X1))),
        "final_state_deviation": float(np.max(np.abs(X2[-1] - X1[-1]))),
        "iae_relative_deviation": abs(iae2 - iae1) / max(abs(iae1), 1e-300),
        "max_abs_u_deviation": float(np.max(np.abs(U2 - U1))),
    }


# ---------------------------------------------------------------------------------------------- MISRA

#: the MISRA C:2012 rules cppcheck's addon reports on the wrapper (P.c with P.h), and why each stays
MISRA_EXCEPTIONS = {
    "2.5": "the header's macros (sizes, parameter offsets) are the API for the user's code; the wrapper's own "
    "translation unit does not use them all",
    "2.2": "the work arrays are declared SZ + 1 long: CasADi's SZ_IW and SZ_W are 0 for an SX function and C has "
    "no zero-length arrays; cppcheck reads the + 0 + 1 as an operation without effect",
    "8.7": "P_reset, P_eval, P_commit (and P_reference) have external linkage because they are the API (the FMU "
    "wrapper calls them); within the wrapper's translation unit only P_step calls them",
}


#: and on the FMI wrapper fmu.c of ``--fmu`` (with P.c's exceptions, through P.h)
FMU_MISRA_EXCEPTIONS = {
    **MISRA_EXCEPTIONS,
    "11.5": "FMI 2.0 passes the instance as fmi2Component, a void pointer: each function converts it to the "
    "instance struct",
    "5.5": "the FMI 2.0 headers define every function name (fmi2GetReal, ...) also as a macro (FMI2_FUNCTION_PREFIX)",
}


def misra_findings(folder: Path, P: str, source: str | None = None) -> list[tuple[str, int, str]]:
    """cppcheck --addon=misra on ``source`` (default ``P.c``, with ``P.h``); CasADi's generated header and the FMI
    headers excluded: (file, line, rule)."""
    exe = _tool("cppcheck", "cppcheck")
    cmd = [exe, "--addon=misra", "--quiet", "--std=c99", f"--suppress=*:*{P}_casadi.h", "--suppress=*:*fmi2*.h",
           "--template={file}:{line}:{id}", source or f"{P}.c"]  # fmt: skip
    res = run_bounded(cmd, folder, "cppcheck")
    out = []
    for line in res.stderr.splitlines():
        mt = re.match(r"(.+?):(\d+):misra-c2012-([\d.]+)$", line.strip())
        if mt:
            out.append((Path(mt.group(1)).name, int(mt.group(2)), mt.group(3)))
    if res.returncode != 0 and not out:
        raise SmcgenIOError(f"cppcheck failed (exit {res.returncode}): {res.stderr.strip()[-300:]}")
    return out


@dataclass(frozen=True)
class Exported:
    """What ``export_controller`` built, as its derived outputs need it: the artifacts, the resolved values, the
    controller's structure, the prefix P, the exported C files (name -> bytes), the parameter vector, the actuator
    limits (None without), the latched x1_ref's (offset, size) in p (None without) and export.json's meta."""

    art: Any
    rv: Any
    st: Any
    P: str
    files: dict[str, bytes]
    p: np.ndarray[Any, Any]
    lim: np.ndarray[Any, Any] | None
    latch: tuple[int, int] | None
    meta: dict[str, Any]
