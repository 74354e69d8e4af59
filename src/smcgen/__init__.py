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
    "load_spec": "smcgen.spec",
    "parse_spec": "smcgen.spec",
    "Spec": "smcgen.spec",
    "derive": "smcgen.design",
    "Design": "smcgen.design",
    "regular_form": "smcgen.regform",
    "RegularForm": "smcgen.regform",
    "run_checks": "smcgen.verify",
    "generate": "smcgen.pipeline",
    "ensure_artifacts": "smcgen.pipeline",
    "load_artifacts": "smcgen.runtime",
    "open_artifacts": "smcgen.provenance",
    "Artifacts": "smcgen.runtime",
    "simulate": "smcgen.simulator",
    "write_results": "smcgen.simulator",
    "SimulationResult": "smcgen.simulator",
    "SpecError": "smcgen.errors",
    "VerificationError": "smcgen.errors",
    "CodegenError": "smcgen.errors",
    "SimulationError": "smcgen.errors",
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
    "write_results",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'smcgen' has no attribute {name!r}")


def __dir__() -> list[str]:
    return __all__
