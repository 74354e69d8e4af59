"""smcgen: barrier-function adaptive NTSMC, derived symbolically and compiled.

The user's path::

    import smcgen
    spec = smcgen.load_spec("derivation/plasma_torch.toml")   # needs SymPy
    design = smcgen.derive(spec)                               # (4)-(29) as SymPy
    folder = smcgen.generate(spec, "generated/plasma_torch")   # C + manifest
    art = smcgen.load_artifacts(folder)                        # CasADi + NumPy only
    res = smcgen.simulate(art, "nominal")                      # arrays

Importing ``smcgen`` loads nothing heavy: the derivation (SymPy) is imported
only when one of its functions is first used, so that a program that only
loads and runs generated controllers never imports SymPy.

This namespace is the public face (docs/design.md, "The public face"): the
applications under :mod:`smcgen.apps` import the library only through it
(tests/test_public_api.py).  Each name is looked up in its stage module the
first time it is used (``_LAZY``: name -> ``module`` or ``module:attribute``
where the public name differs); the ``TYPE_CHECKING`` block below says the
same to a type checker.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

_LAZY = {
    # errors (smcgen.core.errors): what every stage raises and warns
    "SmcgenError": "smcgen.core.errors",
    "SmcgenIOError": "smcgen.core.errors",
    "SmcgenWarning": "smcgen.core.errors",
    "SpecError": "smcgen.core.errors",
    "VerificationError": "smcgen.core.errors",
    "CodegenError": "smcgen.core.errors",
    "SimulationError": "smcgen.core.errors",
    # the spec and the derivation (SymPy)
    "load_spec": "smcgen.model.spec",
    "parse_spec": "smcgen.model.spec",
    "Spec": "smcgen.model.spec",
    "parse_expr": "smcgen.model.expr",
    "to_casadi": "smcgen.model.to_casadi",
    "regular_form": "smcgen.model.regform",
    "RegularForm": "smcgen.model.regform",
    "derive": "smcgen.derivation.design",
    "Design": "smcgen.derivation.design",
    # the design checks and the Lyapunov equation (3)
    "run_checks": "smcgen.verify",
    "Check": "smcgen.verify",
    "acl_exact": "smcgen.verify",
    "disturbance_bound": "smcgen.verify",
    "exact_P": "smcgen.verify",
    "numeric_values": "smcgen.verify",
    "solve_3": "smcgen.core.lyapunov",
    "solve_P_exact": "smcgen.core.lyapunov",
    # the laws
    "get_law": "smcgen.laws",
    "LAW_REGISTRY": "smcgen.laws:REGISTRY",
    "law_log_fields": "smcgen.laws:log_fields",
    # generating, finding and loading artifacts
    "generate": "smcgen.build.pipeline",
    "ensure_artifacts": "smcgen.build.pipeline",
    "resolve_artifacts": "smcgen.build.pipeline",
    "generated_design": "smcgen.build.pipeline",
    "open_artifacts": "smcgen.build.provenance",
    "load_artifacts": "smcgen.runtime.loader",
    "Artifacts": "smcgen.runtime.loader",
    "trust": "smcgen.runtime.loader",
    "stale_reason": "smcgen.runtime.loader",
    "compiler_command": "smcgen.artifacts.cache",
    # the gate: overrides checked against the spec's rules and the design checks
    "resolve": "smcgen.runtime.gate",
    "Resolved": "smcgen.runtime.gate",
    "apply_overrides": "smcgen.runtime.gate",
    "parse_set": "smcgen.runtime.gate",
    "MAX_NAME": "smcgen.core.rules",
    "plant_units": "smcgen.core.rules",
    # simulating, and the disturbance of a scenario
    "simulate": "smcgen.engines.simulator",
    "write_results": "smcgen.engines.simulator",
    "SimulationResult": "smcgen.engines.simulator",
    "ENGINES": "smcgen.engines.simulator",
    "band_limited_noise": "smcgen.engines.simulator",
    "disturbance_grid": "smcgen.engines.fused",
    "disturbance_scaling": "smcgen.engines.fused:scaling",
    # the per-sample step of section 3 (what the exports translate)
    "build_step": "smcgen.engines.steps",
    "controller_function": "smcgen.engines.steps",
    "initial_state": "smcgen.engines.steps",
    "limit_vector": "smcgen.engines.steps",
    "log_fields": "smcgen.engines.steps",
    "rk4": "smcgen.engines.steps",
    "rk4_actuated": "smcgen.engines.steps",
    "structure_of": "smcgen.engines.steps",
    # the metrics of a run
    "run_metrics": "smcgen.core.metrics",
    "METRIC_DEFINITIONS": "smcgen.core.metrics:DEFINITIONS",
    "RESIDUAL_WINDOW": "smcgen.core.metrics",
    "SETTLING_FRACTION": "smcgen.core.metrics",
    # result files: written atomically, read with a size limit
    "atomic_write": "smcgen.artifacts.files",
    "json_safe": "smcgen.artifacts.files",
    "check_output_dir": "smcgen.artifacts.files",
    "NEW_FILE_MODE": "smcgen.artifacts.files",
    "file_sha256": "smcgen.artifacts.files",
    "spec_hash": "smcgen.artifacts.files",
    "read_toml": "smcgen.artifacts.files",
    "read_bytes": "smcgen.artifacts.files",
    "parse_json": "smcgen.artifacts.files",
    "MAX_INPUT_BYTES": "smcgen.artifacts.files",
    "InputRefused": "smcgen.artifacts.files",
    # python-control
    "closed_loop_iosys": "smcgen.interop.python_control",
}

if TYPE_CHECKING:  # the same names for mypy (never run: importing smcgen stays cheap)
    from smcgen.artifacts.cache import compiler_command
    from smcgen.artifacts.files import (
        MAX_INPUT_BYTES,
        NEW_FILE_MODE,
        InputRefused,
        atomic_write,
        check_output_dir,
        file_sha256,
        json_safe,
        parse_json,
        read_bytes,
        read_toml,
        spec_hash,
    )
    from smcgen.build.pipeline import ensure_artifacts, generate, generated_design, resolve_artifacts
    from smcgen.build.provenance import open_artifacts
    from smcgen.core.errors import (
        CodegenError,
        SimulationError,
        SmcgenError,
        SmcgenIOError,
        SmcgenWarning,
        SpecError,
        VerificationError,
    )
    from smcgen.core.lyapunov import solve_3, solve_P_exact
    from smcgen.core.metrics import DEFINITIONS as METRIC_DEFINITIONS
    from smcgen.core.metrics import RESIDUAL_WINDOW, SETTLING_FRACTION, run_metrics
    from smcgen.core.rules import MAX_NAME, plant_units
    from smcgen.derivation.design import Design, derive
    from smcgen.engines.fused import disturbance_grid
    from smcgen.engines.fused import scaling as disturbance_scaling
    from smcgen.engines.simulator import ENGINES, SimulationResult, band_limited_noise, simulate, write_results
    from smcgen.engines.steps import (
        build_step,
        controller_function,
        initial_state,
        limit_vector,
        log_fields,
        rk4,
        rk4_actuated,
        structure_of,
    )
    from smcgen.interop.python_control import closed_loop_iosys
    from smcgen.laws import REGISTRY as LAW_REGISTRY
    from smcgen.laws import get_law
    from smcgen.laws import log_fields as law_log_fields
    from smcgen.model.expr import parse_expr
    from smcgen.model.regform import RegularForm, regular_form
    from smcgen.model.spec import Spec, load_spec, parse_spec
    from smcgen.model.to_casadi import to_casadi
    from smcgen.runtime.gate import Resolved, apply_overrides, parse_set, resolve
    from smcgen.runtime.loader import Artifacts, load_artifacts, stale_reason, trust
    from smcgen.verify import Check, acl_exact, disturbance_bound, exact_P, numeric_values, run_checks

__all__ = [
    "ENGINES",
    "LAW_REGISTRY",
    "MAX_INPUT_BYTES",
    "MAX_NAME",
    "METRIC_DEFINITIONS",
    "NEW_FILE_MODE",
    "RESIDUAL_WINDOW",
    "SETTLING_FRACTION",
    "Artifacts",
    "Check",
    "CodegenError",
    "Design",
    "InputRefused",
    "RegularForm",
    "Resolved",
    "SimulationError",
    "SimulationResult",
    "SmcgenError",
    "SmcgenIOError",
    "SmcgenWarning",
    "Spec",
    "SpecError",
    "VerificationError",
    "__version__",
    "acl_exact",
    "apply_overrides",
    "atomic_write",
    "band_limited_noise",
    "build_step",
    "check_output_dir",
    "closed_loop_iosys",
    "compiler_command",
    "controller_function",
    "derive",
    "disturbance_bound",
    "disturbance_grid",
    "disturbance_scaling",
    "ensure_artifacts",
    "exact_P",
    "file_sha256",
    "generate",
    "generated_design",
    "get_law",
    "initial_state",
    "json_safe",
    "law_log_fields",
    "limit_vector",
    "load_artifacts",
    "load_spec",
    "log_fields",
    "numeric_values",
    "open_artifacts",
    "parse_expr",
    "parse_json",
    "parse_set",
    "parse_spec",
    "plant_units",
    "read_bytes",
    "read_toml",
    "regular_form",
    "resolve",
    "resolve_artifacts",
    "rk4",
    "rk4_actuated",
    "run_checks",
    "run_metrics",
    "simulate",
    "solve_3",
    "solve_P_exact",
    "spec_hash",
    "stale_reason",
    "structure_of",
    "to_casadi",
    "trust",
    "write_results",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module, _, attribute = _LAZY[name].partition(":")
        return getattr(import_module(module), attribute or name)
    raise AttributeError(f"module 'smcgen' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
