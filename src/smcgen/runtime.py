"""Loading generated artifacts: CasADi and NumPy only, never SymPy.

A controller can be shipped with this module alone.  :func:`load_artifacts`
checks the manifest's own digest and the recorded SHA-256 of the C source, then
loads the compiled library from the cache (compiling it if needed); where
there is no C compiler it falls back to CasADi's VM on the serialized
functions, says so on stderr and records it (``Artifacts.backend``).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .errors import CodegenError, CompilerNotFound, SmcgenWarning, SpecError
from .gate import Resolved, resolve
from .manifest import MANIFEST, Manifest, inspect_artifacts, manifest_digest

__all__ = ["MANIFEST", "Artifacts", "load_artifacts", "manifest_digest", "stale_reason"]


def stale_reason(folder: str | Path, spec_hash: str | None) -> str | None:
    """Why the artifacts in ``folder`` cannot serve a spec of content hash ``spec_hash`` (``None``: current).

    :func:`smcgen.manifest.inspect_artifacts` gives the parsed manifest too.
    """
    return inspect_artifacts(folder, spec_hash)[1]


@dataclass
class Artifacts:
    """A loaded artifact set: the manifest and callable CasADi functions.

    Every number of a run goes through :meth:`resolve` (:mod:`smcgen.gate`): overrides are
    checked by the spec's rules and the design checks, and P is re-solved from (3).
    """

    folder: Path
    manifest: Manifest
    backend: str  # "compiled" or "vm"
    library: Path | None
    build: dict[str, Any] | None
    _functions: dict[str, ca.Function] = field(default_factory=dict, repr=False)

    @property
    def name(self) -> str:
        return self.manifest.name

    @property
    def n(self) -> int:
        return self.manifest.n

    @property
    def m(self) -> int:
        return self.manifest.m

    @property
    def laws(self) -> list[str]:
        """Every law these artifacts run, in the registry's order."""
        return self.manifest.law_names

    def function(self, name: str) -> ca.Function:
        """The generated function ``name`` (compiled, or the VM fallback)."""
        if name not in self._functions:
            if name not in self.manifest["functions"]:
                raise CodegenError(f"the artifacts have no function {name!r}")
            if self.backend == "compiled":
                self._functions[name] = ca.external(name, str(self.library))
            else:
                self._functions[name] = self.manifest.deserialize(name)
        return self._functions[name]

    def law_entry(self, law: str) -> dict[str, Any]:
        """The law's runtime descriptor as recorded in the manifest (:mod:`smcgen.laws`)."""
        from .laws import LAW_NAMES, REGISTRY

        if law not in self.manifest["laws"]:
            if law not in LAW_NAMES:
                raise SpecError(f"--law: expected one of {list(LAW_NAMES)}, found {law!r}")
            table = REGISTRY[law].table
            extra = f" (add a [controller.{table}] table to the spec)" if table else ""
            raise SpecError(f"--law: the artifacts have no law {law!r}; they have {self.laws}{extra}")
        return dict(self.manifest["laws"][law])

    def _own(self, law: str) -> dict[str, Any]:
        entry = self.law_entry(law)
        if entry["function"] != law:
            raise SpecError(
                f"law {law!r} has no functions of its own: it runs {entry['function']!r}'s from another initial "
                f"controller state; use step({entry['function']!r}) / controller({entry['function']!r}) with "
                f"initial_controller_state({law!r})"
            )
        return entry

    def step(self, law: str) -> ca.Function:
        """``<name>_step_<law>(x, xc, p, w, nz, dt) -> (x_next, xc_next, log)`` (CONTRACT.md section 3)."""
        return self.function(self._own(law)["step"])

    def controller(self, law: str) -> ca.Function:
        """``<name>_controller_<law>(y, xc, p, dt) -> (u, xc_next, log)``; ``barrier`` refuses (see :meth:`step`)."""
        return self.function(self._own(law)["controller"])

    def step_for(self, law: str) -> ca.Function:
        """The step function that runs ``law`` (``barrier``: the adaptive law's)."""
        return self.function(self.law_entry(law)["step"])

    def controller_for(self, law: str) -> ca.Function:
        """The controller function that runs ``law`` (``barrier``: the adaptive law's)."""
        return self.function(self.law_entry(law)["controller"])

    def scenario(self, name: str | None = None) -> dict[str, Any]:
        """The manifest's entry of scenario ``name`` (default ``nominal``, else the spec's first)."""
        scen = self.manifest["scenarios"]
        if name is None:
            name = self.manifest.default_scenario
        if name not in scen:
            raise SpecError(f"--scenario: no scenario named {name!r}; the spec has {self.manifest.scenario_names}")
        return dict(scen[name], name=name)

    def resolve(
        self,
        law: str | None = None,
        scenario: str | None = None,
        overrides: dict[str, Any] | None = None,
        *,
        x0: Any = None,
        noise_seed: int | None = None,
        force: bool = False,
    ) -> Resolved:
        """The checked numbers of a run (:func:`smcgen.gate.resolve`)."""
        return resolve(self.manifest, law, scenario, overrides, x0=x0, noise_seed=noise_seed, force=force)

    def parameter_vector(
        self,
        overrides: dict[str, Any] | None = None,
        x0: Any = None,
        *,
        law: str | None = None,
        scenario: str | None = None,
        force: bool = False,
    ) -> np.ndarray:
        """The parameter vector ``p`` of a run, packed by the gate (a writable copy).

        ``overrides`` use the spec's keys (CONTRACT.md 5.6); ``x1_ref`` defaults to the x1
        part of ``x0`` (the scenario's unless given); P is re-solved from (3).
        """
        return self.resolve(law, scenario, overrides, x0=x0, force=force).p.copy()

    def initial_controller_state(
        self, law: str, overrides: dict[str, Any] | None = None, *, scenario: str | None = None
    ) -> np.ndarray:
        """xc_0 of ``law`` (``barrier``: mode_0 = 1) with these overrides (a writable copy)."""
        return self.resolve(law, scenario, overrides).xc0.copy()

    def parameter_names(self) -> list[str]:
        return [e.name for e in self.manifest.parameters]


def load_artifacts(folder: str | os.PathLike[str], *, spec_hash: str | None = None, allow_vm: bool = True) -> Artifacts:
    """Load the artifacts in ``folder`` (``generated/<name>`` by default in the CLI).

    Raises
    ------
    CodegenError
        If they are missing, stale for ``spec_hash``, altered, or cannot be loaded.
    """
    from .cache import compiled_library, folder_lock

    folder = Path(folder)
    if not folder.is_dir():
        raise CodegenError(f"cannot use the artifacts: no artifacts in {folder}; run `smcgen generate SPEC`")
    with folder_lock(folder, shared=True):  # a generator writing this folder finishes first
        man, reason = inspect_artifacts(folder, spec_hash)
        if reason is not None or man is None:
            raise CodegenError(f"cannot use the artifacts: {reason}; run `smcgen generate SPEC`")
        if man.get("forced"):
            failed = ", ".join(c["name"] for c in man.get("checks", []) if not c.get("passed", True))
            warnings.warn(
                f"the artifacts in {folder} were emitted with --force although the design fails {failed or 'a check'}",
                SmcgenWarning,
                stacklevel=2,
            )
        c_files = [f for f in man["files"] if f.endswith(".c")]
        try:
            lib, build = compiled_library(folder / c_files[0], man["files"][c_files[0]])
            return Artifacts(folder, man, "compiled", lib, build)
        except CompilerNotFound as exc:
            if not allow_vm:
                raise
            warnings.warn(
                f"{exc}; falling back to CasADi's VM (slower), recorded as backend 'vm'", SmcgenWarning, stacklevel=2
            )
            return Artifacts(folder, man, "vm", None, None)
