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
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

__version__ = "0.1.0"

_LAZY = {
    "load_spec": "smcgen.model.spec",
    "parse_spec": "smcgen.model.spec",
    "Spec": "smcgen.model.spec",
    "derive": "smcgen.derivation.design",
    "Design": "smcgen.derivation.design",
    "regular_form": "smcgen.model.regform",
    "RegularForm": "smcgen.model.regform",
    "run_checks": "smcgen.verify",
    "generate": "smcgen.build.pipeline",
    "ensure_artifacts": "smcgen.build.pipeline",
    "load_artifacts": "smcgen.runtime.loader",
    "open_artifacts": "smcgen.build.provenance",
    "Artifacts": "smcgen.runtime.loader",
    "trust": "smcgen.runtime.loader",
    "simulate": "smcgen.engines.simulator",
    "write_results": "smcgen.engines.simulator",
    "SimulationResult": "smcgen.engines.simulator",
    "SpecError": "smcgen.core.errors",
    "VerificationError": "smcgen.core.errors",
    "CodegenError": "smcgen.core.errors",
    "SimulationError": "smcgen.core.errors",
}

__all__ = [
    "Artifacts",
    "CodegenError",
    "Design",
    "SimulationError",
    "SimulationResult",
    "Spec",
    "SpecError",
    "VerificationError",
    "__version__",
    "derive",
    "ensure_artifacts",
    "generate",
    "load_artifacts",
    "load_spec",
    "open_artifacts",
    "parse_spec",
    "regular_form",
    "run_checks",
    "simulate",
    "trust",
    "write_results",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'smcgen' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
